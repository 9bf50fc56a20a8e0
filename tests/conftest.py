import pytest
import torch


@pytest.fixture
def one_thread():
    """The tensors are small; on a shared machine extra threads only wait for each other."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
