"""Shared test settings: one torch thread, tiny budgets."""

import torch

torch.set_num_threads(1)
