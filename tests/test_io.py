"""The shared writers: atomic, and with the permissions of the umask."""

import os
import stat

import pytest

from ssda_core.io import write_text_atomic
from ssda_core.sim.world import SimConfig, write_dataset


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_outputs_get_the_umask_permissions_not_0600(tmp_path, umask_022):
    """mkstemp / mkdtemp make 0600 / 0700 and a rename keeps them: every output was private."""
    path = tmp_path / "a.json"
    write_text_atomic(path, "{}\n")
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    out = write_dataset(tmp_path / "sim", 1, SimConfig(frames=1, actors=2))
    assert stat.S_IMODE(out.stat().st_mode) == 0o755
    assert stat.S_IMODE((out / "splits.json").stat().st_mode) == 0o644
