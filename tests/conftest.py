"""One torch thread for the whole suite: on a shared 2-core machine more threads only spin."""

import torch

torch.set_num_threads(1)
