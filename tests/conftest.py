"""One torch thread for the test process.

Why: the tests that train run collector worker processes (and the sweep tests nav.train subprocesses) beside the
test process, so its intra-op threads wait on cores that are busy. Measured on a 2-core VM with one other busy
process: a small elementwise loss step took 20 ms on torch's default 2 threads and 1 ms on one
(tests/test_losses.py::test_quantile_huber_loss_minimised_at_true_quantiles: 101 s -> 1 s). Tests that are about
threads set their own count and restore it.
"""

import torch

torch.set_num_threads(1)
