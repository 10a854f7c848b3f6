"""`qrkit dataset merge|filter|split` and their Python forms (issue 27): outputs that are datasets like any
other, episodes copied byte for byte, refusals in one line, a kill that leaves no output or a complete one."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

import qrkit
from killing import kill_when
from qrkit.config import preset
from qrkit.log.dataset import EPISODES, INFO, DatasetError, open_dataset
from qrkit.log.edit import merge, save_split, split
from qrkit.log.validate import inspect_dataset
from qrkit.log.verify import verify_path
from qrkit.rollout.record import record_dataset
from qrkit_cli.main import cli

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample-small"


def invoke(*args: str):
    return CliRunner().invoke(cli, list(args))


def one_line(result, fragment: str) -> None:
    assert result.exit_code == 2 and result.output.count("\n") == 1, result.output
    assert fragment in result.output, result.output


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[Path]:
    """Three recordings of the small task: random with two workers, random resumed, scripted."""
    root = tmp_path_factory.mktemp("recordings")
    record_dataset(root / "two-workers", preset("small"), episodes=4, seed=1, policy="random", workers=2)
    record_dataset(root / "resumed", preset("small"), episodes=2, seed=2, policy="random")
    record_dataset(root / "resumed", preset("small"), episodes=4, seed=2, policy="random", resume=True)
    record_dataset(root / "scripted", preset("small"), episodes=3, seed=3, policy="scripted")
    return [root / "two-workers", root / "resumed", root / "scripted"]


@pytest.fixture(scope="module")
def merged(recordings, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("merged") / "all"
    result = invoke("dataset", "merge", *map(str, recordings), "--out", str(out))
    assert result.exit_code == 0, result.output
    return out


def test_a_merge_of_three_recordings_is_a_valid_dataset_with_every_episode_as_it_was(recordings, merged):
    report = inspect_dataset(merged)
    assert report.problems == [] and report.notes == []
    dataset = open_dataset(merged)
    sources = [open_dataset(path) for path in recordings]
    expected = [(index, row) for index, source in enumerate(sources) for row in source.rows]
    assert [row["episode"] for row in dataset.rows] == list(range(len(expected))) == list(range(11))
    for row, (index, original) in zip(dataset.rows, expected):
        assert (row["source"], row["source_episode"]) == (index, original["episode"])
        assert {k: row[k] for k in ("seed", "outcome", "steps", "return", "sha256", "bytes")} == \
               {k: original[k] for k in ("seed", "outcome", "steps", "return", "sha256", "bytes")}
        assert (merged / row["file"]).read_bytes() == (recordings[index] / original["file"]).read_bytes()
    info = dataset.info
    assert info["recording"] == {"derived": "merge"} and info["totals"]["episodes"] == 11
    assert [s["recording"]["policy"] for s in info["sources"]] == ["random", "random", "scripted"]
    assert [s["episodes"] for s in info["sources"]] == [4, 4, 3]
    assert all(problem is None for _, problem in verify_path(merged))  # re-simulated, identical


def test_a_merged_dataset_trains_offline_and_its_sources_are_untouched(recordings, merged, tmp_path):
    before = [(path / EPISODES).read_bytes() for path in recordings]
    result = invoke("train", "--preset", "fast", "--dataset", str(merged), "--offline", "--steps", "5",
                    "--out", str(tmp_path / "run"))
    assert result.exit_code == 0, result.output
    assert [(path / EPISODES).read_bytes() for path in recordings] == before


@pytest.mark.parametrize("options, keep", [
    (["--outcome", "success"], lambda row: row["outcome"] == "success"),
    (["--seed", "SEED"], lambda row: row["episode"] == 2),
    (["--min-return", "0"], lambda row: row["return"] >= 0),
    (["--episodes", "3-6"], lambda row: 3 <= row["episode"] <= 6),
])
def test_filter_keeps_the_rows_that_match_each_field(merged, tmp_path, options, keep):
    rows = open_dataset(merged).rows
    options = [str(rows[2]["seed"]) if option == "SEED" else option for option in options]
    result = invoke("dataset", "filter", str(merged), *options, "--out", str(tmp_path / "kept"))
    assert result.exit_code == 0, result.output
    kept = open_dataset(tmp_path / "kept")
    expected = [row for row in rows if keep(row)]
    assert expected and [row["sha256"] for row in kept.rows] == [row["sha256"] for row in expected]
    assert [row["source_episode"] for row in kept.rows] == [row["source_episode"] for row in expected]
    assert inspect_dataset(tmp_path / "kept").problems == []


def test_where_save_from_python_is_the_same_as_the_command(merged, tmp_path):
    saved = qrkit.Dataset(merged).where(outcome="success").save(tmp_path / "py")
    result = invoke("dataset", "filter", str(merged), "--outcome", "success", "--out", str(tmp_path / "cli"))
    assert result.exit_code == 0
    assert (tmp_path / "py" / EPISODES).read_bytes() == (tmp_path / "cli" / EPISODES).read_bytes()
    assert len(saved) == len(open_dataset(tmp_path / "cli"))


def test_a_split_is_the_same_for_the_same_seed_and_covers_every_episode_once(merged, tmp_path):
    dataset = open_dataset(merged)
    first = [[row["episode"] for row in part.rows] for part in split(dataset, 0.7, 5)]
    again = [[row["episode"] for row in part.rows] for part in split(dataset, 0.7, 5)]
    other = [[row["episode"] for row in part.rows] for part in split(dataset, 0.7, 6)]
    assert first == again != other
    assert len(first[0]) == round(0.7 * 11) and sorted(first[0] + first[1]) == list(range(11))
    assert first[0] == [0, 1, 2, 3, 5, 6, 7, 8]  # numpy's PCG64 permutation: the same on any machine
    train, val = save_split(dataset, tmp_path / "split", 0.7, 5)
    assert [row["source_episode"] for row in train.rows] == [dataset.rows[k]["source_episode"] for k in first[0]]
    assert inspect_dataset(tmp_path / "split" / "val").problems == [] and len(val) == 3
    result = invoke("dataset", "split", str(merged), "--fraction", "0.7", "--seed", "5", "--out", str(tmp_path / "c"))
    assert result.exit_code == 0, result.output
    for part in ("train", "val"):
        assert (tmp_path / "c" / part / EPISODES).read_bytes() == (tmp_path / "split" / part / EPISODES).read_bytes()


def test_refusals_are_one_line_and_write_nothing(recordings, merged, tmp_path):
    paper = tmp_path / "paper"
    record_dataset(paper, preset("paper"), episodes=1, seed=0, policy="random")
    out = str(tmp_path / "out")
    one_line(invoke("dataset", "merge", str(recordings[0]), str(paper), "--out", out), "its config differs")
    imported = tmp_path / "imported"
    shutil.copytree(recordings[2], imported)
    info = json.loads((imported / INFO).read_text())
    info["recording"]["imported_from"] = "a bag"
    (imported / INFO).write_text(json.dumps(info))
    one_line(invoke("dataset", "merge", str(recordings[0]), str(imported), "--out", out),
             "imported bags merge only with imported bags")
    one_line(invoke("dataset", "merge", str(recordings[0]), str(recordings[0]), "--out", out), "given twice")
    one_line(invoke("dataset", "filter", str(merged), "--outcome", "collision", "--min-return", "1e9", "--out", out),
             "no episodes to write")
    one_line(invoke("dataset", "filter", str(merged), "--out", str(merged / "inside")), "inside the source")
    one_line(invoke("dataset", "split", str(merged), "--fraction", "0.01", "--out", out), "leaves train empty")
    assert not (tmp_path / "out").exists()
    one_line(invoke("dataset", "merge", *map(str, recordings), "--out", str(merged)), "exists; choose another --out")
    one_line(invoke("record", "--preset", "small", "--episodes", "12", "--out", str(merged), "--resume"),
             "made by `qrkit dataset merge`")


def test_overwrite_replaces_only_what_qrkit_dataset_wrote(recordings, tmp_path):
    out = tmp_path / "out"
    assert invoke("dataset", "merge", *map(str, recordings[:2]), "--out", str(out)).exit_code == 0
    assert invoke("dataset", "merge", *map(str, recordings), "--out", str(out), "--overwrite").exit_code == 0
    assert len(open_dataset(out)) == 11
    (out / "notes.txt").write_text("mine")
    one_line(invoke("dataset", "merge", *map(str, recordings), "--out", str(out), "--overwrite"),
             "holds notes.txt, which qrkit did not write")
    assert (out / "notes.txt").read_text() == "mine" and len(open_dataset(out)) == 11
    link = tmp_path / "link"
    link.symlink_to(out)
    one_line(invoke("dataset", "merge", str(recordings[0]), "--out", str(link), "--overwrite"), "a symlink")
    plain = tmp_path / "plain"
    plain.mkdir()
    (plain / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not what qrkit dataset writes there"):
        merge([open_dataset(recordings[0])], plain, overwrite=True)
    assert (plain / "notes.txt").read_text() == "mine"


SLOW_MERGE = """
import sys, time
from qrkit.log.dataset import open_dataset
from qrkit.log.edit import merge
merge([open_dataset(path) for path in sys.argv[2:]], sys.argv[1], on_episode=lambda row: time.sleep(0.2))
"""


def test_a_merge_killed_midway_leaves_no_output_and_the_next_one_completes(recordings, tmp_path):
    out = tmp_path / "all"
    partial = tmp_path / "all.partial"
    kill_when([sys.executable, "-c", SLOW_MERGE, str(out), *map(str, recordings)],
              lambda: len(list((partial / "data").glob("*.mcap"))) >= 3, what="merge")
    assert partial.is_dir() and not out.exists()
    result = subprocess.run([sys.executable, "-m", "qrkit_cli", "dataset", "merge", *map(str, recordings),
                             "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert not partial.exists() and inspect_dataset(out).problems == [] and len(open_dataset(out)) == 11


def test_what_a_stranger_left_beside_or_in_the_output_is_never_taken(recordings, merged, tmp_path):
    one_line(invoke("dataset", "split", str(merged), "--fraction", "0.5", "--out", str(merged.parent)),
             "holds the source")  # a split over a folder that holds its own source
    aside = tmp_path / ".out.qrkit-replaced"
    aside.mkdir()
    (aside / "mine.txt").write_text("mine")
    partial = tmp_path / "out.partial"
    partial.mkdir()
    (partial / ".qrkit-partial").touch()
    (partial / "mine.txt").write_text("mine")
    one_line(invoke("dataset", "merge", str(recordings[0]), "--out", str(tmp_path / "out")), "not an output qrkit")
    (partial / "mine.txt").unlink()
    assert invoke("dataset", "merge", str(recordings[0]), "--out", str(tmp_path / "out")).exit_code == 0
    assert invoke("dataset", "merge", *map(str, recordings), "--out", str(tmp_path / "out"),
                  "--overwrite").exit_code == 0
    assert (aside / "mine.txt").read_text() == "mine" and not partial.exists()
    recording = tmp_path / "recording"
    shutil.copytree(recordings[2], recording)
    one_line(invoke("dataset", "merge", str(recordings[0]), "--out", str(recording), "--overwrite"),
             "a recording is replaced only by `qrkit record --overwrite`")


@pytest.mark.parametrize("field, value, message", [("seed", 5, "holds episode"), ("steps", 5000, "steps and outcome"),
                                                   ("source_episode", 2, "holds episode")])
def test_a_row_that_does_not_describe_its_file_is_not_copied(recordings, tmp_path, field, value, message):
    source = tmp_path / "source"
    shutil.copytree(recordings[0], source)
    rows = [json.loads(line) for line in (source / EPISODES).read_text().splitlines()]
    rows[1][field] = value
    (source / EPISODES).write_text("".join(json.dumps(row) + "\n" for row in rows))
    one_line(invoke("dataset", "filter", str(source), "--out", str(tmp_path / "out")), message)
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.partial").exists()


@pytest.mark.parametrize("text", ["3-", "1 - 2", " 3-4", "+1-+2", "1_0-2", "\u0663-\u0664", "5-2"])
def test_an_episode_range_is_plain_digits(merged, tmp_path, text):
    result = invoke("dataset", "filter", str(merged), "--episodes", text, "--out", str(tmp_path / "out"))
    assert result.exit_code == 2 and "--episodes" in result.output, result.output


def test_two_merges_into_one_output_never_take_each_others_files(recordings, tmp_path):
    out, partial = tmp_path / "all", tmp_path / "all.partial"
    first = subprocess.Popen([sys.executable, "-c", SLOW_MERGE, str(out), *map(str, recordings)])
    try:
        deadline = time.monotonic() + 60
        while not list((partial / "data").glob("*.mcap")):  # the first is at work
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        one_line(invoke("dataset", "merge", *map(str, recordings), "--out", str(out)), "qrkit dataset is writing")
    finally:
        assert first.wait(timeout=60) == 0
    assert inspect_dataset(out).problems == [] and len(open_dataset(out)) == 11 and not partial.exists()
    assert not (out / ".lock").exists()
