"""Small helpers shared by several test modules."""

from __future__ import annotations

import torch


class ListDataset(torch.utils.data.Dataset):
    """Samples given as a list, following the dataset contract."""

    def __init__(self, samples):
        self.samples = samples

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        return self.samples[i]

    def describe(self, i):
        return f"list item {i}"
