"""``angel certs``: certificates for a lab, for people who have never used openssl.

A thin Typer shell over :mod:`angel.security` (the ``cryptography`` package does the work; no
``openssl`` command is needed). ``angel.cli`` registers it::

    app.command("certs")(certs_command)

Verbs::

    angel certs init DIR --host coordinator.lab.example   lab CA + router and module certificates
    angel certs modules DIR                               module certificates a lab made before lacks
    angel certs worker DIR WID                            a worker's certificate (CN worker-WID)
    angel certs user DIR NAME                             an operator's certificate (CN user-NAME)
    angel certs revoke DIR worker-WID|user-NAME           off the roster for good
    angel certs list DIR                                  who is on the roster, until when

``init --password`` makes a lab where every certificate comes with a random password
(user/password authentication on top of TLS).
Bad input prints one ``error:`` line on stderr and exits 2, never a traceback.
"""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, NoReturn

import typer

if TYPE_CHECKING:  # imported where used: `angel --help` should not pay for it
    from angel import security as S

__all__ = ["CertsAction", "certs_command"]


class CertsAction(StrEnum):
    init = "init"
    modules = "modules"
    worker = "worker"
    user = "user"
    revoke = "revoke"
    list = "list"


def _fail(message: str) -> NoReturn:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _rel(p: Path) -> str:
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def _connect_hint(lab: Path, port: int) -> str:
    from angel import security as S

    try:
        hosts = S.lab_roster(lab).hosts
    except S.SecurityError:
        hosts = ()
    host = hosts[0] if hosts else "ROUTER-HOST"
    return f"tls/{host}:{port}" if ":" not in host else f"tls/[{host}]:{port}"


def _say_init(lab: Path, router: S.Issued, coord: S.Issued, port: int) -> None:
    from angel import security as S

    names = S.certificate_names(router.bundle / S.CERT)
    d = _rel(lab)
    typer.echo(f"Made a lab certificate authority in {d}/ (certificates valid until {router.not_after:%Y-%m-%d}).\n")
    typer.echo(f"  {d}/{S.CA_KEY:<14} the CA's private key: keep it on this machine only; whoever has it can")
    typer.echo(f"  {'':<{len(d) + 15}} issue certificates for your farm")
    typer.echo(f"  {d}/router/{'':<7} the router's certificate, valid for: {', '.join(names)}")
    pw = " and password" if coord.password else ""
    typer.echo(f"  {d}/coordinator/{'':<2} the Monitor's (coordinator's) certificate{pw}")
    typer.echo(f"  {d}/netmaker/{'':<5} the NetMaker's certificate{pw}")
    typer.echo(f"  {d}/executor/{'':<5} the Executor's certificate{pw}")
    if coord.password:
        typer.echo(f"  {d}/{S.USERS:<14} the router's user/password list (private)")
    typer.echo(f"\nOn this machine, start the farm with:\n  angel up --tls {d} --listen tls/0.0.0.0:{port}\n")
    typer.echo(f"Workers and operators must connect by one of those names, e.g. --connect {_connect_hint(lab, port)}")
    typer.echo("(a name that is not there fails the TLS check: `angel certs init` a new lab to add one).")
    typer.echo(f"Next: `angel certs worker {d} WID` for each worker, `angel certs user {d} NAME` for each operator.")


def _say_member(lab: Path, issued: S.Issued, kind: str, name: str, port: int) -> None:
    from angel import security as S

    b = _rel(issued.bundle)
    connect = _connect_hint(lab, port)
    what = "worker" if kind == "worker" else "operator"
    typer.echo(f"Issued {what} {name}: certificate CN {issued.identity}, valid until {issued.not_after:%Y-%m-%d}"
               + (", with a password" if issued.password else "") + ".\n")
    files = ", ".join(f.name for f in (*issued.files, *((issued.password,) if issued.password else ())))
    where = "the worker machine" if kind == "worker" else f"{name}'s machine"
    typer.echo(f"Copy the folder {b}/ ({files}) to {where}. {S.KEY}"
               + (f" and {S.PASSWORD} are" if issued.password else " is")
               + " its identity: copy over ssh, keep it private (mode 0600), e.g.")
    if kind == "worker":
        typer.echo(f"  scp -rp {b} {name}-host:angel-tls\nand start the worker there with:")
        typer.echo(f"  angel worker --tls angel-tls --id {name} --connect {connect}")
    else:
        typer.echo(f"  scp -rp {b} {name}-laptop:.config/angel/tls\nand use it there with:")
        typer.echo(f"  angel submit FILE --tls ~/.config/angel/tls --connect {connect}")
    typer.echo(f"\nThen restart `angel up` on the router's machine: its access list is read at start, "
               f"so {issued.identity} gets in only after that.")


def certs_command(
    action: Annotated[CertsAction, typer.Argument(
        metavar="ACTION", help="init, modules, worker, user, revoke or list.", show_default=False)],
    directory: Annotated[Path, typer.Argument(metavar="DIR", help="The lab's certificate folder (made by init).",
                                              show_default=False)],
    name: Annotated[str | None, typer.Argument(
        metavar="[NAME]", help="worker: its id; user: the operator's name; revoke: worker-WID or user-NAME.",
        show_default=False)] = None,
    host: Annotated[list[str] | None, typer.Option(
        "--host", metavar="NAME|IP", help="init: a name or address clients use to reach the router "
        "(repeat, or comma-separate; localhost, 127.0.0.1 and ::1 are always added).")] = None,
    days: Annotated[int, typer.Option("--days", min=1, help="Validity of the issued certificates.")] = 825,
    password: Annotated[bool, typer.Option("--password", help="init: also issue a random password with every "
                                           "certificate of this lab (user/password on top of certificates).")] = False,
    force: Annotated[bool, typer.Option("--force", help="worker/user/modules: issue again though one exists.")] = False,
    port: Annotated[int | None, typer.Option("--port", help="The router's port, for the printed commands "
                                              "(default: angel up's).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print what was made as JSON.")] = False,
) -> None:
    """Make certificates for a lab farm: a CA and router certificate (init), one per worker, one per operator.

    Everything lives in DIR on the machine that runs `angel up`; each command says which folder to copy to which machine. No openssl needed.
    """
    from angel import security as S

    port = port or S.DEFAULT_PORT
    try:
        if action is CertsAction.init:
            hosts = [h for arg in (host or []) for h in arg.split(",") if h.strip()]
            if not hosts:
                _fail("init needs --host NAME: the name (or IP) workers will use to reach this machine, "
                      "e.g. --host coordinator.lab.example")
            if name is not None:
                _fail(f"init takes no NAME (got {name!r}); give host names with --host")
            router, coord = S.init_lab(directory, hosts, days=days, password=password)
            if as_json:
                typer.echo(json.dumps({"ca": str(directory / S.CA_CERT), "hosts": list(
                    S.certificate_names(router.bundle / S.CERT)), "issued": [_j(router), _j(coord)]}))
            else:
                _say_init(directory, router, coord, port)
        elif action is CertsAction.modules:
            if name is not None or host:
                _fail("modules takes only the lab folder: angel certs modules DIR [--force]")
            made = S.issue_modules(directory, days=days, force=force)
            if as_json:
                typer.echo(json.dumps({"issued": [_j(i) for i in made]}))
            elif not made:
                typer.echo(f"Every module of {_rel(directory)} has its certificate already "
                           "(--force issues them again).")
            else:
                for i in made:
                    typer.echo(f"Issued module {i.identity}: {_rel(i.bundle)}/, valid until {i.not_after:%Y-%m-%d}.")
                typer.echo("\n`angel up --tls` on this machine finds them in the lab folder. To run a module "
                           "elsewhere, copy its folder there (over ssh; key.pem is its identity), e.g.\n"
                           f"  angel netmaker --tls netmaker-tls --connect {_connect_hint(directory, port)}")
        elif action in (CertsAction.worker, CertsAction.user):
            if name is None:
                _fail(f"{action.value} needs a NAME: angel certs {action.value} {directory} "
                      f"{'WID' if action is CertsAction.worker else 'NAME'}")
            if host:
                _fail("--host is for init only")
            issue = S.issue_worker if action is CertsAction.worker else S.issue_user
            issued = issue(directory, name, days=days, password=True if password else None, force=force)
            if as_json:
                typer.echo(json.dumps(_j(issued)))
            else:
                _say_member(directory, issued, action.value, name, port)
        elif action is CertsAction.revoke:
            if name is None:
                _fail(f"revoke needs the identity: angel certs revoke {directory} worker-WID (or user-NAME)")
            S.revoke(directory, name)
            if as_json:
                typer.echo(json.dumps({"revoked": name}))
            else:
                typer.echo(f"Revoked {name}: its bundle is deleted here and the name can never be issued again.\n"
                           f"Restart `angel up` now: until the router restarts, {name} keeps its access. "
                           "(Its certificate still passes TLS until it expires; the access list gives it nothing.)")
        else:
            _list(directory, as_json)
    except S.SecurityError as e:
        _fail(str(e))


def _j(issued: S.Issued) -> dict[str, object]:
    return {"identity": issued.identity, "bundle": str(issued.bundle), "files": [str(f) for f in issued.files],
            "password": str(issued.password) if issued.password else None,
            "not_after": issued.not_after.isoformat()}


def _list(lab: Path, as_json: bool) -> None:
    from angel import security as S

    if not (lab / S.CA_CERT).is_file():
        _fail(f"{lab}: no lab here (run `angel certs init {lab} --host HOST`)")
    roster = S.lab_roster(lab)
    rows: list[dict[str, object]] = []
    for ident, bundle in ([("router", lab / "router")] + [(m, lab / m) for m in S.MODULES]
                          + [(S.identity("worker", w), lab / "workers" / w) for w in roster.active_workers()]
                          + [(S.identity("operator", u), lab / "users" / u) for u in roster.active_users()]):
        cert = bundle / S.CERT
        expires = S.certificate_expiry(cert).isoformat() if cert.is_file() else None
        rows.append({"identity": ident, "bundle": str(bundle), "not_after": expires})
    if as_json:
        typer.echo(json.dumps({"hosts": list(roster.hosts), "members": rows, "revoked": list(roster.revoked)}))
        return
    typer.echo(f"Lab {lab} — router names: {', '.join(roster.hosts)}")
    for r in rows:
        until = str(r["not_after"])[:10] if r["not_after"] else "(bundle copied away or deleted here)"
        typer.echo(f"  {r['identity']:<28} until {until}  {_rel(Path(str(r['bundle'])))}")
    if roster.revoked:
        typer.echo(f"Revoked: {', '.join(roster.revoked)}")
