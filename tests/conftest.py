"""Shared test settings: one torch thread (tests run beside other work; results stay exact)."""

import torch

torch.set_num_threads(1)
torch.set_flush_denormal(True)
