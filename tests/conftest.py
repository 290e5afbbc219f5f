"""Set-up shared by every test: one intra-op thread, from the start of the session on.

The tests' tensors are tiny, so more threads gain nothing, and on a machine whose cores are busy
(a training run beside the suite) the threads' contention makes the suite several times slower.
"""

from __future__ import annotations

import pytest
import torch


def pytest_configure(config):
    torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _one_thread():
    """Puts the one thread back after each test: code under test can change the count, and the
    tests and module-scoped fixtures after it would run on the changed count. TorchRL's batched
    environments do when they close, to min(count when torchrl was imported, count + number of
    environments); setting the count before collection imports torchrl makes that 1 here."""
    yield
    torch.set_num_threads(1)
