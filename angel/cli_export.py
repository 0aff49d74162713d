"""``angel export`` and ``angel predict``: a run's winner as a file the user's own code runs, and
that file's outputs for a data file. Thin Typer shells over :mod:`angel.export`; ``angel.cli``
registers them. Bad input (no such run or net, a stage without ranked nets, a data file that does
not fit the model) prints one ``error:`` line on stderr and exits 2."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, NoReturn

import typer

from angel.exceptions import AngelError

__all__ = ["export_command", "predict_command"]


def _fail(message: str) -> NoReturn:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def export_command(
    run: Annotated[str, typer.Argument(metavar="RUN", help="A run id (or a unique prefix), or a run directory.",
                                       show_default=False)],
    net: Annotated[str | None, typer.Argument(metavar="[NET]", help="The net's id (or use --best/--consistent).",
                                              show_default=False)] = None,
    runs: Annotated[Path, typer.Option("--runs", help="The directory given to `angel up --runs` / `angel run --runs`.")
                    ] = Path("runs"),
    best: Annotated[str | None, typer.Option("--best", metavar="STAGE", help="The stage's best net (as `angel report` "
                                                                             "ranks them).", show_default=False)] = None,
    consistent: Annotated[str | None, typer.Option(
        "--consistent", metavar="STAGE", help="The best repeat of the stage's consistently good architecture.",
        show_default=False)] = None,
    fmt: Annotated[str, typer.Option("--format", help="onnx (onnxruntime), torchscript (torch.jit.load) or "
                                                      "safetensors (weights + description).")] = "onnx",
    out: Annotated[Path | None, typer.Option("--out", "-o", help="The file to write (a folder: a file named after "
                                                                 "the net in it).", show_default=False)] = None,
) -> None:
    """Write a net of a run as one model that runs from raw inputs (the data's modalities
    concatenated in its meta order): its best weights, its input centring folded in; a MAMMOTH
    net's frozen FeNNs and Task Net composed."""
    from angel.export import FORMATS, export, load

    if fmt not in FORMATS:
        _fail(f"--format {fmt!r}: one of {', '.join(FORMATS)}")
    if out is None:
        _fail("--out FILE is required")
    try:
        loaded = load(run, net, runs=runs, best=best, consistent=consistent)
        path = export(loaded, fmt, out)
    except AngelError as e:
        _fail(str(e))
    except OSError as e:
        _fail(f"{e.filename or out}: cannot write ({e.strerror or e})")
    d = loaded.desc
    inputs = " + ".join(f"{i.name} ({i.width})" for i in d.inputs)
    typer.echo(f"wrote {path}: net {d.net_id} ({d.stage}, best epoch {d.best_epoch}), "
               f"{d.n_inputs} raw inputs [{inputs}] -> {d.outputs} outputs"
               + (f"; FeNNs {', '.join(d.fenns)} composed in" if d.fenns else ""))


def predict_command(
    model: Annotated[Path, typer.Argument(metavar="MODEL", help="A model file from `angel export` (or any ONNX or "
                                                                "TorchScript model of one float input).",
                                          show_default=False)],
    data: Annotated[Path, typer.Option("--in", help="A data file in ANGEL's NPZ format.", show_default=False)],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Where to write <split>/outputs (NPZ).",
                                             show_default=False)] = None,
) -> None:
    """The model's outputs for every split of a data file (train/outputs, test/outputs, ...)."""
    from angel.export import predict

    try:
        got = predict(model, data, out)
    except AngelError as e:
        _fail(str(e))
    except OSError as e:
        _fail(f"{e.filename or out}: cannot write ({e.strerror or e})")
    for key, y in got.items():
        typer.echo(f"{key}: {y.shape[0]} x {y.shape[1] if y.ndim > 1 else 1}")
    if out is not None:
        typer.echo(f"wrote {out}")
