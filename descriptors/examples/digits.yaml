# Handwritten digits (the UCI set, scikit-learn's bundled copy; E. Alpaydin and C. Kaynak, CC BY 4.0):
# 1,797 8x8 images of 0-9, half of each class to train and half to test, in digits.npz beside this
# file (made with `angel data digits --out digits.npz`). A fifth of the training images validate:
# they pick each net's best epoch and the winners, so the test half only measures. Three stages of
# 64-H-10 nets: the thesis's rule (full-batch gradient descent on SSE), Adam (torch.optim.Adam's
# rule) on SSE, and what a PyTorch or scikit-learn user would write: relu hidden units, softmax
# outputs and cross-entropy, Adam on mini-batches of 64 with weight decay.
# bench/digits.py trains this in one process and compares the best test accuracy with
# scikit-learn's MLPClassifier on the same split.
name: digits
seed: 1

data:
  digits:
    path: digits.npz

stages:
  sgd:
    kind: plain
    data: digits
    hidden: [8, 16, 24]
    repeats: 2
    validation: 0.2
    train: {max_epochs: 3000, learning_rate: [0.01, 0.03], eval_every: 10, patience: 500}
    fitness: [classification_error, sse]   # winners by validation accuracy; sse picks best epochs

  adam:
    kind: plain
    data: digits
    hidden: [8, 16, 24]
    repeats: 2
    validation: 0.2
    train: {max_epochs: 1500, learning_rate: [0.01, 0.03], optimizer: adam, eval_every: 10, patience: 300}
    fitness: [classification_error, sse]

  cross_entropy:
    kind: plain
    data: digits
    hidden: [32, 64, 100]
    repeats: 3
    validation: 0.2
    activations: {hidden: relu}            # the outputs are a softmax: loss cross_entropy's default
    train: {max_epochs: 300, learning_rate: [0.001, 0.003], optimizer: adam, loss: cross_entropy, batch: 64,
            weight_decay: 0.01, eval_every: 5, patience: 100}
    fitness: [classification_error, sse]   # sse: each net's own loss, here its cross-entropy
