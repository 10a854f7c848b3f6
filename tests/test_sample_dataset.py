"""The committed sample dataset regenerates byte for byte from the command on its card."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from qrkit import provenance
from qrkit.config import preset
from qrkit.log.dataset import read_info, read_rows
from qrkit.rollout.record import record_dataset

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample-small"


@pytest.fixture
def no_git_revision(monkeypatch):
    monkeypatch.setenv(provenance.GIT_REVISION_ENV, "")
    provenance.git_revision.cache_clear()
    yield
    provenance.git_revision.cache_clear()


def test_the_card_gives_the_command():
    card = (SAMPLE / "README.md").read_text()
    info = read_info(SAMPLE)
    command = (f"qrkit record --out datasets/sample-small --preset small --policy {info['recording']['policy']} "
               f"--episodes {info['totals']['episodes']} --seed {info['recording']['seed']} --overwrite")
    assert command in card


def test_sample_is_small():
    assert sum(p.stat().st_size for p in SAMPLE.rglob("*") if p.is_file()) <= 2_000_000


def test_sample_regenerates_byte_identically(tmp_path, no_git_revision):
    info = read_info(SAMPLE)
    rows = read_rows(SAMPLE)
    assert info["config"] == preset("small").to_dict()
    regenerated = record_dataset(
        tmp_path, preset("small"), episodes=len(rows), seed=info["recording"]["seed"],
        policy=info["recording"]["policy"],
    )
    assert regenerated == rows
    for row in rows:
        assert (tmp_path / row["file"]).read_bytes() == (SAMPLE / row["file"]).read_bytes()
    assert json.loads((tmp_path / "meta/info.json").read_text()) == info
