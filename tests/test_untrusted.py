"""Every file qrkit reads may come from a stranger: hostile logs, dataset folders, configs and run
folders give one line and a clean exit, never a traceback, a hang, a read outside the folder or a
deleted file; and two writers never share a folder."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import struct
import time
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from qrkit.agents.checkpoint import load_checkpoint
from qrkit.files import exclusive
from qrkit.log.validate import inspect_dataset
from qrkit_cli.main import cli
from untrusted import SAMPLE, mutations, read_everywhere

SECRET = b"SECRET-BYTES-OUTSIDE-THE-DATASET"


@pytest.fixture(autouse=True)
def no_hangs():
    """A reader that blocks (on a FIFO, on /dev/zero) fails the test instead of hanging the suite."""
    def stuck(*_):
        raise TimeoutError("a reader hung")

    previous = signal.signal(signal.SIGALRM, stuck)
    signal.alarm(240)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


def cli_run(*args: str):
    result = CliRunner().invoke(cli, [str(a) for a in args])
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        f"{type(result.exception).__name__}: {result.exception}"
    assert "Traceback" not in result.output
    return result


# ---- hostile episode files --------------------------------------------------------------------------

def test_a_seeded_mutation_corpus_meets_every_reader_with_one_line_errors(tmp_path):
    """CRC-fixed rewrites, truncations, flipped bytes, huge size fields: 0 tracebacks over 210 inputs
    (tests/fuzz_readers.py goes on for as long as one likes)."""
    refused = 0
    for k, (name, data) in enumerate(mutations(seed=0, count=210)):
        try:
            refused += bool(read_everywhere(data, tmp_path / str(k)))
        except Exception as exc:  # noqa: BLE001 - any other exception is the bug this test is for
            pytest.fail(f"{name}: {type(exc).__name__}: {exc}")
        shutil.rmtree(tmp_path / str(k))
    assert refused >= 150  # most damage is seen; a byte flipped inside an image is not damage


def test_the_sample_reads_cleanly_everywhere(tmp_path):
    """The harness itself: a good file gives no error at all."""
    assert read_everywhere((SAMPLE / "data/episode_000000.mcap").read_bytes(), tmp_path) == []


# ---- hostile dataset folders ------------------------------------------------------------------------

@pytest.fixture
def dataset(tmp_path) -> Path:
    root = tmp_path / "ds"
    shutil.copytree(SAMPLE, root)
    (tmp_path / "secret.mcap").write_bytes(SECRET)
    return root


def _rows(root: Path) -> list[dict]:
    return [json.loads(line) for line in (root / "meta/episodes.jsonl").read_text().splitlines()]


def _set_rows(root: Path, rows: list) -> None:
    (root / "meta/episodes.jsonl").write_text("".join(json.dumps(row) + "\n" for row in rows))


def _edit(kind: str, root: Path) -> None:
    rows, data = _rows(root), root / "data/episode_000001.mcap"
    if kind == "traversal":
        _set_rows(root, [rows[0], {**rows[1], "file": "data/../../secret.mcap"}, *rows[2:]])
    elif kind == "absolute":
        _set_rows(root, [rows[0], {**rows[1], "file": "/etc/passwd"}, *rows[2:]])
    elif kind == "null-row":
        _set_rows(root, [rows[0], None, *rows[2:]])
    elif kind == "no-file":
        _set_rows(root, [rows[0], {k: v for k, v in rows[1].items() if k != "file"}, *rows[2:]])
    elif kind == "file-number":
        _set_rows(root, [rows[0], {**rows[1], "file": 7}, *rows[2:]])
    elif kind == "duplicate":
        _set_rows(root, [rows[0], rows[1], rows[1], *rows[2:]])
    elif kind == "info-without-config":
        info = json.loads((root / "meta/info.json").read_text())
        del info["config"]
        (root / "meta/info.json").write_text(json.dumps(info))
    elif kind == "fifo":
        data.unlink()
        os.mkfifo(data)
    elif kind == "dev-zero":
        data.unlink()
        data.symlink_to("/dev/zero")
    elif kind == "symlink-out":
        data.unlink()
        data.symlink_to(root.parent / "secret.mcap")
    elif kind == "data-symlink":
        shutil.move(root / "data", root.parent / "data-elsewhere")
        (root / "data").symlink_to(root.parent / "data-elsewhere")
    elif kind == "info-fifo":
        (root / "meta/info.json").unlink()
        os.mkfifo(root / "meta/info.json")
    elif kind == "index-dev-zero":
        (root / "meta/episodes.jsonl").unlink()
        (root / "meta/episodes.jsonl").symlink_to("/dev/zero")


HOSTILE = ["traversal", "absolute", "null-row", "no-file", "file-number", "duplicate", "info-without-config", "fifo",
           "dev-zero", "symlink-out", "data-symlink", "info-fifo", "index-dev-zero"]


@pytest.mark.parametrize("kind", HOSTILE)
def test_every_reader_refuses_a_hostile_dataset_in_one_line(dataset, tmp_path, kind):
    _edit(kind, dataset)
    started = time.monotonic()
    results = {
        "info": cli_run("info", dataset),
        "verify": cli_run("verify", dataset),
        "train": cli_run("train", "--out", tmp_path / "run", "--preset", "fast", "--steps", "20", "--dataset", dataset,
                         "--offline"),
        "view": cli_run("view", dataset, "--save", tmp_path / "view.rrd", "--no-spawn"),
    }
    for command, result in results.items():
        assert result.exit_code in (1, 2), f"{command} accepted a dataset with {kind}: {result.output}"
        assert SECRET.decode() not in result.output and "root:" not in result.output  # nothing read from outside
    assert "INVALID" in results["info"].output
    assert time.monotonic() - started < 120  # and nothing hangs
    assert not (tmp_path / "view.rrd").exists()


def test_resume_leaves_a_user_file_and_an_outside_folder_alone(dataset, tmp_path):
    (dataset / "data/README.txt").write_text("mine")
    result = cli_run("record", "--out", dataset, "--preset", "small", "--episodes", "3", "--seed", "0", "--resume")
    assert (dataset / "data/README.txt").read_text() == "mine"
    assert (tmp_path / "secret.mcap").read_bytes() == SECRET
    assert result.exit_code in (0, 2)


# ---- two writers ------------------------------------------------------------------------------------

def test_a_second_recording_in_a_folder_is_refused_naming_the_holder(tmp_path):
    root = tmp_path / "ds"
    assert cli_run("record", "--out", root, "--preset", "small", "--episodes", "1").exit_code == 0
    before = sorted(p.name for p in root.rglob("*"))
    with exclusive(root, "a qrkit recording"):
        result = cli_run("record", "--out", root, "--preset", "small", "--episodes", "2", "--resume")
    assert result.exit_code == 2 and f"pid {os.getpid()}" in result.output, result.output
    assert sorted(p.name for p in root.rglob("*")) == before  # the lock file went with its holder
    assert inspect_dataset(root).ok


def test_a_second_training_in_a_run_folder_is_refused(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    with exclusive(run, "a qrkit training run"):
        result = cli_run("train", "--out", run, "--preset", "fast", "--steps", "10")
    assert result.exit_code == 2 and f"pid {os.getpid()}" in result.output, result.output
    assert not (run / "config.json").exists()


# ---- run folders ------------------------------------------------------------------------------------

def test_resume_falls_back_past_a_truncated_checkpoint_and_still_matches(tmp_path):
    args = ["--preset", "fast", "--steps", "300", "--checkpoint-every", "100", "--seed", "1"]
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert cli_run("train", "--out", whole, *args).exit_code == 0
    shutil.copytree(whole, cut)
    newest = cut / (cut / "last").read_text().strip()
    newest.write_bytes(newest.read_bytes()[:1000])  # a disk that filled up mid-copy
    result = CliRunner().invoke(cli, ["train", "--out", str(cut), *args, "--resume"])
    assert result.exit_code == 0, result.output
    assert "resuming from step_000000200.pt, the newest intact checkpoint" in result.stderr
    assert _rows_without_timing(cut) == _rows_without_timing(whole)
    again = load_checkpoint(newest)["agent"]["online"]
    first = load_checkpoint(whole / newest.relative_to(cut))["agent"]["online"]
    assert all(torch.equal(again[name], first[name]) for name in first)  # trained again, to the bit


def _rows_without_timing(run: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in row.items() if k != "steps_per_s"} for row in rows]


@pytest.mark.parametrize("pointer", ["/etc/passwd", "../whole/checkpoints/step_000000100.pt", "checkpoints/../x.pt"])
def test_the_last_pointer_cannot_leave_the_run_folder(tmp_path, pointer):
    run = tmp_path / "run"
    assert cli_run("train", "--out", run, "--preset", "fast", "--steps", "100", "--checkpoint-every",
                   "100").exit_code == 0
    (run / "last").write_text(pointer + "\n")
    result = cli_run("train", "--out", run, "--preset", "fast", "--steps", "200", "--checkpoint-every", "100",
                     "--resume")
    assert result.exit_code == 2 and "not a checkpoint in checkpoints/" in result.output
    assert cli_run("eval", run, "--episodes", "1").exit_code == 2


# ---- configs ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, words", [
    ("world: {num_obstacles: " + "9" * 400 + "}\n", "world.num_obstacles: at most 10000"),
    ("camera: {width: 100000, height: 100000}\n", "camera.width: at most 1024"),
    ("lidar: {beams: 100000000}\n", "lidar.beams: at most 10000"),
    ("world: {size: 1.0e+9}\n", "world.size: at most 1000"),
    ("episode: {max_steps: 1000000000}\n", "episode.max_steps"),
    ("a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
     "world: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]\n", "aliases"),
    ("[" * 100_000 + "]" * 100_000 + "\n", "nested too deeply"),
])
def test_a_hostile_config_is_one_line(tmp_path, text, words):
    path = tmp_path / "task.yaml"
    path.write_text(text)
    started = time.monotonic()
    result = cli_run("record", "--out", tmp_path / "ds", "--config", path, "--episodes", "1")
    assert result.exit_code == 2 and words in result.output, result.output
    assert time.monotonic() - started < 10
    assert not (tmp_path / "ds").exists()


def test_a_config_file_too_large_to_be_one_is_refused_unread(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_bytes(b"#" * (50 << 20))
    started = time.monotonic()
    result = cli_run("config", "--config", path)
    assert result.exit_code == 2 and "more than the" in result.output
    assert time.monotonic() - started < 5


def test_a_training_config_is_bounded_too(tmp_path):
    path = tmp_path / "train.yaml"
    path.write_text("agent: {replay_size: 100000000000}\n")
    result = cli_run("train", "--out", tmp_path / "run", "--config", path)
    assert result.exit_code == 2 and "agent.replay_size: at most 10000000 (" in result.output, result.output


# ---- the machine's faults ---------------------------------------------------------------------------

def test_a_full_disk_is_one_line(tmp_path, monkeypatch):
    import qrkit.rollout.record

    def full(*_, **__):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "ds/data/episode_000000.mcap.partial"))

    monkeypatch.setattr(qrkit.rollout.record, "pool_map", full)
    result = cli_run("record", "--out", tmp_path / "ds", "--preset", "small", "--episodes", "1")
    assert result.exit_code == 2
    assert "No space left on device" in result.output and "--resume" in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_eval_checks_its_outputs_before_it_runs(tmp_path):
    started = time.monotonic()
    for option, target in (("--out", tmp_path / "missing/report.json"), ("--plot", tmp_path)):
        result = cli_run("eval", "scripted", "--preset", "paper", "--episodes", "200", option, target)
        assert result.exit_code == 2, result.output
    assert time.monotonic() - started < 10  # 200 paper episodes would take minutes


# ---- well-formed files with values no episode can hold ----------------------------------------------

def _with_values(kind: str) -> bytes:
    """The sample episode rewritten (every CRC right) with one NaN range or one action id outside Table I."""
    from qrkit.log import messages as msg
    from untrusted import GOOD, _rewrite

    def edit(topic: str, data: bytes) -> bytes:
        if kind == "nan-range" and topic == msg.SCAN:
            ranges = msg.decode(msg.SCAN, [data])["ranges"][0]
            at = data.rindex(ranges.tobytes())
            return data[:at] + struct.pack("<f", float("nan")) + data[at + 4:]
        if kind == "action-99" and topic == msg.STEP:
            columns = msg.decode(msg.STEP, [data])
            if int(columns["step"][0]) == 3:
                old = struct.pack("<IIi", int(columns["episode"][0]), 3, int(columns["action"][0]))
                return data.replace(old, struct.pack("<IIi", int(columns["episode"][0]), 3, 99), 1)
        return data

    return _rewrite(GOOD.read_bytes(), edit_message=edit)


@pytest.mark.parametrize("kind, words", [("nan-range", "lidar ranges that are not finite"),
                                         ("action-99", "action ids outside the config's 11 actions")])
def test_values_no_episode_can_hold_are_refused_and_reported(tmp_path, kind, words):
    from qrkit.log.reader import LogError, read_episode
    from qrkit.log.validate import inspect_episode

    path = tmp_path / "episode.mcap"
    path.write_bytes(_with_values(kind))
    with pytest.raises(LogError, match=words):
        read_episode(path)
    assert any(words in problem for problem in inspect_episode(path).problems)
