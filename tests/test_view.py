"""`qrkit view`'s recordings, read back from the .rrd with Rerun's own reader and held against the logs."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from qrkit.config import preset
from qrkit.errors import QrkitError
from qrkit.eval.metrics import summarize
from qrkit.log.reader import read_episode
from qrkit.log.recorder import EpisodeFile
from qrkit.provenance import provenance
from qrkit.rollout.metrics import EpisodeResult, shortest_path_length
from qrkit.rollout.policies import ScriptedPolicy
from qrkit.sim import NavEnv
from qrkit.sim.geometry import distances_to_boxes
from qrkit.sim.reward import TERMS
from qrkit.typed import plain
from qrkit.view import DEFAULT_SAVE, Outputs, choose_outputs, view

SAMPLE = Path(__file__).resolve().parents[1] / "datasets" / "sample-small"
EPISODES = sorted((SAMPLE / "data").glob("episode_*.mcap"))


class Recording:
    """An .rrd's recording store as plain Python: static components and timed rows per entity."""

    def __init__(self, path: Path):
        self.static: dict[str, dict] = defaultdict(dict)
        self.timed: dict[str, list[dict]] = defaultdict(list)
        for chunk in RrdReader(path).stream():
            batch = chunk.to_record_batch()
            names = [n for n in batch.schema.names if n != "rerun.controls.RowId"]
            columns = {n: _plain(batch.column(n)) for n in names}
            for i in range(batch.num_rows):
                row = {n: columns[n][i] for n in names if columns[n][i] is not None}
                if chunk.is_static:
                    self.static[chunk.entity_path].update(row)
                else:
                    self.timed[chunk.entity_path].append(row)
        for rows in self.timed.values():
            rows.sort(key=lambda row: row.get("step", row.get("train_step")))
        self.blueprint_views: set[tuple[str, str, str]] = set()  # (view class, origin, name)
        reader = RrdReader(path)
        for store in reader.blueprints():
            for chunk in reader.stream(store=store):
                batch = chunk.to_record_batch()
                fields = [f"ViewBlueprint:{f}" for f in ("class_identifier", "space_origin", "display_name")]
                columns = [_plain(batch.column(f)) if f in batch.schema.names else [] for f in fields]
                self.blueprint_views |= {(kind[0], origin[0], name[0]) for kind, origin, name in zip(*columns)}

    def entities(self) -> set[str]:
        return set(self.static) | set(self.timed)

    def column(self, entity: str, component: str) -> list:
        return [row[component] for row in self.timed[entity] if component in row]

    def scalars(self, entity: str) -> np.ndarray:
        return np.array([v[0] for v in self.column(entity, "Scalars:scalars")])


def _plain(column: pa.Array) -> list:
    if pa.types.is_timestamp(column.type) or pa.types.is_duration(column.type):
        column = column.cast(pa.int64())
    return column.to_pylist()


def yaw_poses(log) -> np.ndarray:
    q = log.poses[:, 3:]
    yaw = np.arctan2(2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2))
    return np.concatenate([log.poses[:, :2], yaw[:, None]], axis=1)


def colour_of(recording: Recording, entity: str) -> int:
    return recording.timed[entity][0]["LineStrips2D:colors"][0]


def packed(rgb) -> int:
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 255


@pytest.fixture(scope="module")
def logs():
    return [read_episode(path) for path in EPISODES]


@pytest.fixture(scope="module")
def sample(tmp_path_factory) -> Recording:
    path = tmp_path_factory.mktemp("view") / "sample.rrd"
    summary = view([SAMPLE], Outputs(save=path, spawn=False))
    assert (summary.worlds, summary.episodes, summary.training_runs) == (4, 4, 0)
    return Recording(path)


# -- episodes -----------------------------------------------------------------------------------


def test_trajectory_has_a_row_per_step_and_ends_at_the_logged_final_pose(sample, logs):
    for i, log in enumerate(logs):
        rows = sample.timed[f"/worlds/{i}/map/runs/sample-small/trajectory"]
        steps = int(log.steps[-1])
        assert [row["step"] for row in rows] == list(range(steps + 1))
        assert [row["sim_time"] for row in rows] == log.times_ns.tolist()
        strips = [row["LineStrips2D:strips"][0] for row in rows]
        assert [len(strip) for strip in strips] == list(range(1, steps + 2))  # it grows by one pose a step
        np.testing.assert_array_equal(np.array(strips[-1]), log.poses[:, :2].astype(np.float32))
        assert strips[-1][-1] == log.poses[-1, :2].astype(np.float32).tolist()


def test_heading_arrow_points_along_the_logged_yaw(sample, logs):
    log = logs[2]
    rows = sample.timed["/worlds/2/map/runs/sample-small/heading"]
    vectors = np.array([row["Arrows2D:vectors"][0] for row in rows])
    np.testing.assert_allclose(np.arctan2(vectors[:, 1], vectors[:, 0]), yaw_poses(log)[:, 2], atol=1e-5)
    assert rows[0]["Arrows2D:labels"] == ["sample-small"]


def test_lidar_hits_lie_on_obstacle_surfaces_at_the_measured_range(sample, logs):
    log = logs[2]
    config, world = log.config, log.world
    rows = sample.timed["/worlds/2/map/runs/sample-small/lidar"]
    assert len(rows) == len(log.steps)
    surfaces = np.concatenate([world.obstacle_boxes, world.wall_boxes])
    poses = yaw_poses(log)
    for k in (0, len(rows) // 2, len(rows) - 1):
        points = np.array(rows[k]["Points2D:positions"], np.float64).reshape(-1, 2)
        ranges = log.scans[k]
        assert len(points) == np.count_nonzero(ranges < config.lidar.range_max) > 0
        # In beam order, each hit is its beam's range away from the robot centre...
        np.testing.assert_allclose(np.hypot(*(points - poses[k, :2]).T), ranges[ranges < config.lidar.range_max],
                                   atol=1e-4)
        to_box = distances_to_boxes(points, surfaces).min(axis=1)
        to_goal = np.abs(np.hypot(*(points - world.goal).T) - world.goal_radius)
        assert np.minimum(to_box, to_goal).max() < 1e-3  # ...and on the surface of a cube, a wall or the goal


def test_camera_rows_are_the_logged_mono8_frames(sample, logs):
    log = logs[1]
    entity = "/worlds/1/camera/sample-small"
    image_format = sample.static[entity]["Image:format"][0]
    assert (image_format["width"], image_format["height"]) == (80, 80)
    assert (image_format["color_model"], image_format["channel_datatype"]) == (1, 6)  # L, U8: gray, not depth
    buffers = sample.column(entity, "Image:buffer")
    assert len(buffers) == len(log.frames)
    np.testing.assert_array_equal(np.array(buffers[-1][0], np.uint8), log.frames[-1].ravel())


def test_reward_terms_return_and_goal_distance_equal_the_log(sample, logs):
    for i, log in enumerate(logs):
        for term in TERMS:
            entity = f"/worlds/{i}/reward/sample-small/{term}"
            np.testing.assert_array_equal(sample.scalars(entity), log.reward_terms[term])
            assert sample.static[entity]["SeriesLines:names"] == [f"{term} (sample-small)"]
        np.testing.assert_array_equal(sample.scalars(f"/worlds/{i}/return/sample-small"), np.cumsum(log.rewards))
        assert sample.scalars(f"/worlds/{i}/return/sample-small")[-1] == pytest.approx(
            json.loads((SAMPLE / "meta/episodes.jsonl").read_text().splitlines()[i])["return"])
        np.testing.assert_array_equal(sample.scalars(f"/worlds/{i}/goal_distance/sample-small"), log.goals[:, 0])


def test_outcome_is_one_text_log_entry_at_the_last_step(sample, logs):
    for i, log in enumerate(logs):
        (row,) = sample.timed[f"/worlds/{i}/outcome/sample-small"]
        assert row["step"] == log.steps[-1]
        text = row["TextLog:text"][0]
        assert text.startswith(f"sample-small: {log.outcomes[-1]} after {log.steps[-1]} steps")
        assert row["TextLog:level"] == [{"success": "INFO", "timeout": "WARN"}[log.outcomes[-1]]]


def test_map_is_the_world_with_the_obstacle_term_reach(sample, logs):
    log = logs[0]
    world, reward = log.world, log.config.reward
    static = {name: sample.static[f"/worlds/0/map/{name}"] for name in
              ("walls", "cubes", "influence", "goal", "goal_zone", "start")}
    assert sample.static["/worlds/0/map"]["Transform3D:scale"] == [[1.0, -1.0, 1.0]]  # y up, for display only
    np.testing.assert_allclose(static["cubes"]["Boxes2D:half_sizes"], np.full((len(world.obstacles), 2), 0.5))
    np.testing.assert_allclose(static["cubes"]["Boxes2D:centers"], world.obstacles, atol=1e-6)
    assert static["goal"]["Points2D:positions"] == [world.goal.astype(np.float32).tolist()]
    assert static["goal"]["Points2D:radii"] == [world.goal_radius]
    zone = np.array(static["goal_zone"]["LineStrips2D:strips"][0])
    np.testing.assert_allclose(np.hypot(*(zone - world.goal).T), reward.goal_distance, atol=1e-5)
    rings = static["influence"]["LineStrips2D:strips"]
    assert len(rings) == len(world.obstacles) + reward.walls_are_obstacles
    for ring, box in zip(rings, world.obstacle_boxes):
        # Exactly where the obstacle term starts: reward.obstacle_distance (1.5 m) from the cube's surface.
        np.testing.assert_allclose(distances_to_boxes(np.array(ring, np.float64), box[None])[:, 0],
                                   reward.obstacle_distance, atol=1e-5)
    assert static["start"]["Arrows2D:origins"] == [world.start[:2].astype(np.float32).tolist()]


def test_an_episode_given_by_two_paths_is_drawn_once(tmp_path, logs):
    path = tmp_path / "twice.rrd"
    summary = view([SAMPLE, EPISODES[1], SAMPLE], Outputs(save=path, spawn=False))
    assert (summary.worlds, summary.episodes) == (4, 4)  # in the dataset and on its own: once
    recording = Recording(path)
    assert not any("episode_000001" in e for e in recording.entities())
    (table,) = recording.static["/overview/table"]["TextDocument:text"]
    assert "| sample-small | 4 | 75% | 0% | 25% |" in table and "1 episodes given twice" in table


def test_inputs_of_the_same_name_are_labelled_by_their_folder(tmp_path):
    for folder, episode in (("a", EPISODES[3]), ("b", EPISODES[2])):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "ep.mcap").write_bytes(episode.read_bytes())
    path = tmp_path / "labels.rrd"
    view([tmp_path / "a" / "ep.mcap", tmp_path / "b" / "ep.mcap", tmp_path / "b" / "ep.mcap"],
         Outputs(save=path, spawn=False))
    recording = Recording(path)
    labels = [recording.timed[f"/worlds/{k}/map/runs/{key}/heading"][0]["Arrows2D:labels"][0]
              for k, key in ((0, "a_ep"), (1, "b_ep"))]
    assert labels == ["a/ep", "b/ep"]  # the same PATH twice is one input


def test_blueprint_lays_out_map_camera_series_and_log_per_world(sample):
    for i in range(4):
        for kind, origin, name in [("2D", f"/worlds/{i}", "map"), ("2D", f"/worlds/{i}/camera/sample-small", None),
                                   ("TimeSeries", f"/worlds/{i}/reward", "reward terms"),
                                   ("TimeSeries", f"/worlds/{i}/return", "return so far"),
                                   ("TimeSeries", f"/worlds/{i}/goal_distance", "goal distance (m)"),
                                   ("TextLog", f"/worlds/{i}/outcome", "outcome")]:
            assert any(v[:2] == (kind, origin) and name in (None, v[2]) for v in sample.blueprint_views), origin


def test_same_inputs_give_the_same_recording_contents(tmp_path, sample):
    again = tmp_path / "again.rrd"
    view([SAMPLE], Outputs(save=again, spawn=False))
    assert Recording(again).timed == sample.timed
    assert Recording(again).static == sample.static
    assert {name for rows in sample.timed.values() for row in rows for name in row if ":" not in name} == {
        "step", "sim_time"}  # no wall-clock log_time timeline


# -- return quantiles -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def quantile_episode(tmp_path_factory):
    """A scripted episode whose file also has /qrkit/quantiles (made-up values, one row per state)."""
    root = tmp_path_factory.mktemp("quantiles")
    (root / "data").mkdir()
    config, n = preset("small"), 4
    env, policy = NavEnv(config), ScriptedPolicy(config)
    written = []
    try:
        observation, _ = env.reset(seed=7)
        policy.reset(7)
        episode = EpisodeFile(root, 0, 7, config, env.world, provenance(), quantiles=True)
        episode.write(env.last_record)
        while not (env.last_record.terminated or env.last_record.truncated):
            record, action = env.last_record, policy.act(observation)
            rng = np.random.default_rng(record.step)
            values = (np.sort(rng.standard_normal((len(config.robot.actions), n)), axis=1) + record.step)
            episode.write_quantiles(record.step, record.sim_time_ns, values.astype(np.float32), action)
            written.append((values.astype(np.float32), action))
            observation, *_ = env.step(action)
            episode.write(env.last_record)
        episode.close()
    finally:
        env.close()
    return root / "data" / "episode_000000.mcap", written


def test_quantiles_are_drawn_per_state_with_the_chosen_action_apart(tmp_path, quantile_episode):
    file, written = quantile_episode
    log = read_episode(file)
    assert log.quantiles is not None and len(log.quantiles.step) == len(written)
    path = tmp_path / "q.rrd"
    view([file], Outputs(save=path, spawn=False))
    recording = Recording(path)
    base = "/worlds/0/quantiles/episode_000000"
    chosen, others = recording.timed[f"{base}/chosen"], recording.timed[f"{base}/actions"]
    assert [row["step"] for row in chosen] == log.quantiles.step.tolist()
    taus = log.quantiles.taus
    for k, (values, action) in enumerate(written):
        np.testing.assert_array_equal(np.array(chosen[k]["BarChart:values"][0]["buffer"], np.float32), values[action])
        x = np.array(chosen[k]["BarChart:abscissa"][0]["buffer"])
        np.testing.assert_allclose(x, action + (taus - 0.5) * 0.8, atol=1e-6)  # the chosen action's slot
        rest = np.array(others[k]["BarChart:values"][0]["buffer"], np.float32)
        np.testing.assert_array_equal(rest, np.delete(values, action, axis=0).ravel())
    assert chosen[0]["BarChart:color"] != others[0]["BarChart:color"]
    for a in range(values.shape[0]):
        np.testing.assert_allclose(recording.scalars(f"/worlds/0/q_mean/episode_000000/a{a}"),
                                   [v[a].mean() for v, _ in written], rtol=1e-6)
    assert any(v[:2] == ("BarChart", base) for v in recording.blueprint_views)


def test_an_episode_without_quantiles_has_no_quantile_entities_or_views(sample):
    assert not any("/quantiles/" in e or "/q_mean/" in e for e in sample.entities())
    assert not any(kind == "BarChart" for kind, _, _ in sample.blueprint_views)


# -- eval reports --------------------------------------------------------------------------------


def synthetic_report(logs) -> dict:
    """A report (docs/eval-report.md) of two policies on the sample's first two worlds: `logged`
    drove them as the sample did, `straight` heads at the goal and collides after three steps."""
    config = logs[0].config
    worlds = [{"episode": k, "seed": log.episode_seed, "world": log.world.to_dict()} for k, log in enumerate(logs)]
    results: dict[str, list[EpisodeResult]] = {"logged": [], "straight": []}
    for k, log in enumerate(logs):
        start, goal = log.world.start, log.world.goal
        distance = math.hypot(goal[0] - start[0], goal[1] - start[1])
        shortest = shortest_path_length(distance, config.reward.goal_distance)
        results["logged"].append(EpisodeResult(
            k, log.episode_seed, log.outcomes[-1], int(log.steps[-1]), float(log.rewards.sum()),
            float(log.path_lengths[-1]), distance, shortest, yaw_poses(log)))
        heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
        line = [[start[0] + t * math.cos(heading), start[1] + t * math.sin(heading), heading] for t in (0, .5, 1, 1.5)]
        results["straight"].append(EpisodeResult(k, log.episode_seed, "collision", 3, -20.0, 1.5, distance, shortest,
                                                 np.array(line)))
    return {"format": "qrkit-eval-report", "format_version": 1, "provenance": {}, "config": config.to_dict(),
            "seed": 0, "episodes": len(logs), "step_budget": None,
            "bootstrap": {"resamples": 10, "seed": 0, "confidence": 0.95},
            "policies": [{"name": "logged", "kind": "builtin"}, {"name": "straight", "kind": "builtin"}],
            "worlds": worlds, "per_episode": {name: [r.to_dict() for r in rows] for name, rows in results.items()},
            "aggregate": {name: plain(summarize(rows)) for name, rows in results.items()}, "comparison": []}


@pytest.fixture
def report_file(tmp_path, logs):
    path = tmp_path / "report.json"
    path.write_text(json.dumps(synthetic_report(logs[:2]), indent=2, sort_keys=True))
    return path


def test_eval_report_draws_each_world_once_with_every_policys_path(tmp_path, report_file, logs):
    path = tmp_path / "report.rrd"
    summary = view([report_file], Outputs(save=path, spawn=False))
    assert (summary.worlds, summary.episodes) == (2, 4)
    recording = Recording(path)
    report = json.loads(report_file.read_text())
    for k in range(2):
        colours = set()
        for policy in ("logged", "straight"):
            row = report["per_episode"][policy][k]
            rows = recording.timed[f"/worlds/{k}/map/runs/{policy}/trajectory"]
            assert len(rows) == len(row["path"])
            np.testing.assert_allclose(rows[-1]["LineStrips2D:strips"][0][-1], row["path"][-1][:2], atol=1e-6)
            colours.add(colour_of(recording, f"/worlds/{k}/map/runs/{policy}/trajectory"))
            (outcome,) = recording.timed[f"/worlds/{k}/outcome/{policy}"]
            assert outcome["step"] == row["steps"]
            assert outcome["TextLog:text"][0].startswith(f"{policy}: {row['outcome']} after {row['steps']} steps")
            labels = recording.timed[f"/worlds/{k}/map/runs/{policy}/heading"][-1]["Arrows2D:labels"]
            assert labels == [policy]
        assert len(colours) == 2
        # The paths animate on sim time too: step × control period.
        times = [r["sim_time"] for r in recording.timed[f"/worlds/{k}/map/runs/straight/trajectory"]]
        assert times == [0, 500_000_000, 1_000_000_000, 1_500_000_000]
    assert not any("/camera/" in e or "/reward/" in e for e in recording.entities())  # a report has no sensors


def test_report_and_dataset_share_worlds_of_the_same_content(tmp_path, report_file):
    path = tmp_path / "both.rrd"
    summary = view([SAMPLE, report_file], Outputs(save=path, spawn=False))
    # The report's "logged" policy drove exactly the logged paths: those come from the logs, once.
    assert (summary.worlds, summary.episodes) == (4, 6)
    recording = Recording(path)
    assert {e.split("/")[5] for e in recording.entities() if e.startswith("/worlds/0/map/runs/")} == {
        "sample-small", "straight"}
    assert len({colour_of(recording, f"/worlds/0/map/runs/{run}/trajectory")
                for run in ("sample-small", "straight")}) == 2
    (outcomes,) = [rows for entity, rows in recording.timed.items() if entity == "/worlds/0/outcome/sample-small"]
    assert len(outcomes) == 1


# -- training runs -------------------------------------------------------------------------------


def write_run(root: Path, rows: list[dict], torn: str = "") -> Path:
    root.mkdir()
    (root / "config.json").write_text("{}\n")
    (root / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows) + torn)
    return root


METRIC_ROWS = [
    {"kind": "episode", "step": 7, "return": -24.5, "outcome": "collision"},
    {"kind": "episode", "step": 30, "return": 3.25, "outcome": "success"},
    {"kind": "train", "step": 50, "loss": float("nan"), "success_rate": None, "epsilon": 0.9},
    {"kind": "episode", "step": 61, "return": 12.0, "outcome": "success"},
    {"kind": "train", "step": 100, "loss": 0.75, "q_mean": -1.5, "success_rate": 0.5, "epsilon": 0.8},
    {"kind": "train", "step": 150, "loss": 0.5, "q_mean": 2.25, "success_rate": 2 / 3, "epsilon": 0.7},
]


def test_training_curves_equal_metrics_jsonl(tmp_path):
    run = write_run(tmp_path / "my-run", METRIC_ROWS, torn='{"kind": "episode", "st')
    other = write_run(tmp_path / "other-run", METRIC_ROWS[:2])
    path = tmp_path / "train.rrd"
    summary = view([run, other], Outputs(save=path, spawn=False))
    assert (summary.worlds, summary.episodes, summary.training_runs) == (0, 0, 2)
    recording = Recording(path)
    expected = {"return": ([7, 30, 61], [-24.5, 3.25, 12.0]), "loss": ([100, 150], [0.75, 0.5]),  # NaN left out
                "q_mean": ([100, 150], [-1.5, 2.25]),
                "success_rate": ([100, 150], [0.5, 2 / 3]), "epsilon": ([50, 100, 150], [0.9, 0.8, 0.7])}
    for metric, (steps, values) in expected.items():
        entity = f"/training/{metric}/my-run"
        assert [row["train_step"] for row in recording.timed[entity]] == steps
        assert recording.scalars(entity).tolist() == values
    assert recording.static["/training/return/my-run"]["SeriesLines:colors"] != \
        recording.static["/training/return/other-run"]["SeriesLines:colors"]
    assert "/training/loss/other-run" not in recording.entities()
    assert {("TimeSeries", f"/training/{m}") for m in expected} <= {v[:2] for v in recording.blueprint_views}


def test_a_run_from_before_a_metric_was_logged_gets_no_empty_plot_of_it(tmp_path):
    rows = [{key: value for key, value in row.items() if key != "q_mean"} for row in METRIC_ROWS]
    path = tmp_path / "old.rrd"
    view([write_run(tmp_path / "old-run", rows)], Outputs(save=path, spawn=False))
    plots = {v[1] for v in Recording(path).blueprint_views if v[0] == "TimeSeries"}
    assert plots == {"/training/return", "/training/success_rate", "/training/loss", "/training/epsilon"}


def test_a_real_training_run_is_read_as_train_writes_it(tmp_path):
    from qrkit.train.config import train_preset
    from qrkit.train.loop import train

    config = train_preset("fast")
    config.steps, config.checkpoint_every, config.log_every = 300, 300, 100
    train(tmp_path / "run", config, seed=0)
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    path = tmp_path / "train.rrd"
    view([tmp_path / "run"], Outputs(save=path, spawn=False))
    recording = Recording(path)
    episodes = [r for r in rows if r["kind"] == "episode"]
    assert recording.scalars("/training/return/run").tolist() == [r["return"] for r in episodes]
    assert recording.scalars("/training/epsilon/run").tolist() == [r["epsilon"] for r in rows if r["kind"] == "train"]
    assert [row["train_step"] for row in recording.timed["/training/success_rate/run"]] == [100, 200, 300]


# -- outputs and errors --------------------------------------------------------------------------


@pytest.mark.parametrize("save, spawn, environ, expected", [
    (None, None, {"DISPLAY": ":0"}, Outputs(None, True)),
    (None, None, {"WAYLAND_DISPLAY": "wayland-0"}, Outputs(None, True)),
    (None, None, {}, Outputs(DEFAULT_SAVE, False, True)),  # no display: saved (replacing), never drawn for nobody
    (None, False, {"DISPLAY": ":0"}, Outputs(DEFAULT_SAVE, False, True)),
    ("x.rrd", None, {"DISPLAY": ":0"}, Outputs(Path("x.rrd"), False)),
    ("x.rrd", True, {}, Outputs(Path("x.rrd"), True)),
    (None, True, {}, Outputs(None, True)),
])
def test_choose_outputs(save, spawn, environ, expected):
    assert choose_outputs(save, spawn, environ) == expected


def test_save_replaces_a_file_only_with_overwrite_never_a_link_and_only_when_complete(tmp_path):
    path = tmp_path / "view.rrd"
    path.write_bytes(b"an earlier recording")
    with pytest.raises(QrkitError, match="exists; choose another --save or pass --overwrite"):
        view([SAMPLE], Outputs(save=path, spawn=False))
    theirs = tmp_path / "theirs.txt"
    theirs.write_text("keep")
    link = tmp_path / "link.rrd"
    link.symlink_to(theirs)
    with pytest.raises(QrkitError, match="exists and is not a regular file"):
        view([SAMPLE], Outputs(save=link, spawn=False, overwrite=True))
    assert theirs.read_text() == "keep"
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(EPISODES[1].read_bytes()[:3000])
    with pytest.raises(QrkitError):
        view([damaged], Outputs(save=path, spawn=False, overwrite=True))
    assert path.read_bytes() == b"an earlier recording"  # a failed recording replaces nothing
    view([SAMPLE], Outputs(save=path, spawn=False, overwrite=True))
    assert path.read_bytes() != b"an earlier recording" and not list(tmp_path.glob("*.partial"))


def test_paths_that_cannot_be_viewed_are_refused_by_name(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "other.json").write_text('{"format": "something-else"}')
    cases = {tmp_path / "missing": "no such file or folder", tmp_path / "empty": "not a qrkit dataset folder",
             tmp_path / "notes.txt": "not a dataset folder, episode .mcap",
             tmp_path / "other.json": "not a qrkit eval report"}
    out = tmp_path / "out.rrd"
    for path, message in cases.items():
        with pytest.raises(QrkitError, match=message) as error:
            view([SAMPLE, path], Outputs(save=out, spawn=False))
        assert str(path) in str(error.value)
        assert not out.exists()  # refused before anything is written


def test_a_damaged_episode_leaves_no_half_written_file(tmp_path):
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(EPISODES[3].read_bytes()[:5000])
    out = tmp_path / "out.rrd"
    with pytest.raises(QrkitError, match="damaged.mcap"):
        view([EPISODES[3], damaged], Outputs(save=out, spawn=False))
    assert not out.exists()
