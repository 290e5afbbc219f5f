"""Set-up shared by every test: one intra-op thread for the whole session.

The tests' tensors are tiny, so more threads gain nothing, and on a machine whose cores are busy
(a training run beside the suite) the threads' contention makes the suite several times slower.
"""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
