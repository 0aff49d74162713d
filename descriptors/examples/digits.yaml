# Handwritten digits (the UCI set, scikit-learn's bundled copy; E. Alpaydin and C. Kaynak, CC BY 4.0):
# 1,797 8x8 images of 0-9, half of each class to train and half to test, in digits.npz beside this
# file (made with `angel data digits --out digits.npz`). A fifth of the training images validate:
# they pick each net's best epoch and the winners, so the test half only measures. Two stages of
# 64-H-10 nets: the thesis's rule (gradient descent on SSE) and Adam (torch.optim.Adam's rule).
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
