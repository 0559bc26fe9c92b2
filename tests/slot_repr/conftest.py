import pytest
import torch

# Tiny models: one thread is as fast, and leaves the other core to whatever else runs.
torch.set_num_threads(1)

from synthetic import squares  # noqa: E402


@pytest.fixture(scope="session")
def square_frames():
    return squares(96)
