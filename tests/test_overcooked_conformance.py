"""Every recorded reference game (../shared/conformance/overcooked) replays with zero mismatches."""
from pathlib import Path

import pytest

from envs.overcooked.conformance import main, replay

CONFORMANCE = Path(__file__).resolve().parents[1] / ".." / "shared" / "conformance" / "overcooked"
FILES = sorted(CONFORMANCE.glob("*/*.jsonl.gz"))


def test_all_ten_recordings_present():
    assert len(FILES) == 10, f"expected 10 recordings under {CONFORMANCE}, found {len(FILES)}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: f"{p.parent.name}/{p.name.split('.')[0]}")
def test_replay_is_exact(path):
    mismatches = replay(path)
    assert mismatches == [], "\n".join(map(str, mismatches[:20]))
