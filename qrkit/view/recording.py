"""Turn the PATHs given to `qrkit view` into one Rerun recording, saved to a file and/or streamed to
a viewer.

Entity layout (every world drawn once; runs that drove the same world share its tab):

    /worlds/<i>/map                                                  a transform that shows y up
    /worlds/<i>/map/{walls,cubes,influence,goal,goal_zone,start}     static, world metres
    /worlds/<i>/map/runs/<run>/{trajectory,robot,heading,lidar}      per step
    /worlds/<i>/camera/<run>                                         mono8 frames
    /worlds/<i>/reward/<run>/<term>, /return/<run>, /goal_distance/<run>   scalars
    /worlds/<i>/quantiles/<run>/{actions,chosen}, /q_mean/<run>/a<k>       when quantiles were logged
    /worlds/<i>/outcome/<run>                                        text log at the last step
    /worlds/<i>/map/runs/<run>/path, /worlds/<i>/scene/...           the whole path, static; the 3D scene
    /training/{return,success_rate,loss,epsilon}/<run>               scalars on train_step
    /overview/table                                                  markdown: each run's outcomes and route

"Same world" means the same world.json content, and a path drawn once is not drawn again (an eval
report's episode that `eval --record` also logged comes from the log, with its camera and rewards).
Recording contents depend on the inputs alone: no log-time timeline, no wall-clock properties
(Rerun's recording and row ids are still fresh per run, which is how a viewer tells recordings
apart).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr

from qrkit.config import SimConfig
from qrkit.files import TEMP_SUFFIX, output_file
from qrkit.log import messages as msg
from qrkit.palette import Colour, run_colour
from qrkit.sim import OUTCOMES
from qrkit.sim.world import World
from qrkit.view import style
from qrkit.view.blueprint import OVERVIEW_TABLE, RunPanels, WorldTab, build_blueprint
from qrkit.view.episode import draw_episode, yaws
from qrkit.view.report import draw_report_episode
from qrkit.view.runs import Run
from qrkit.view.scene import draw_world
from qrkit.view.sources import Episodes, Report, Source, TrainingRun, ViewError, open_sources
from qrkit.view.training import draw_training

APPLICATION_ID = "qrkit"
DRAWN_TOPICS = (msg.IMAGE, msg.SCAN, msg.ODOM, msg.STEP, msg.QUANTILES)  # /tf repeats /odom; /cmd_vel isn't drawn
DEFAULT_SAVE = Path("qrkit-view.rrd")


@dataclass(frozen=True)
class Outputs:
    save: Path | None
    spawn: bool
    overwrite: bool = False
    """Whether an existing regular file at `save` may be replaced (never a symlink or anything else)."""


def choose_outputs(save: str | Path | None, spawn: bool | None, environ: Mapping[str, str] = os.environ, *,
                   overwrite: bool = False) -> Outputs:
    """Where the recording goes: `spawn` None means "a viewer if there is a display and no --save";
    with no viewer and no --save it is written to DEFAULT_SAVE (replacing a regular file of that name, the
    last such recording), so nothing is ever drawn for nobody."""
    if spawn is None:
        spawn = save is None and bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))
    if save is None and not spawn:
        save, overwrite = DEFAULT_SAVE, True
    return Outputs(save=None if save is None else Path(save), spawn=spawn, overwrite=overwrite)


@dataclass
class Summary:
    worlds: int
    episodes: int
    training_runs: int


@dataclass
class RunTally:
    """One row of the overview table: what a run's drawn episodes ended in."""

    label: str
    outcomes: dict[str, int] = field(default_factory=lambda: dict.fromkeys(OUTCOMES, 0))
    success_lengths: list[float] = field(default_factory=list)

    def add(self, outcome: str, path_length: float) -> None:
        self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1
        if outcome == "success":
            self.success_lengths.append(path_length)


class _Drawing:
    """What has been drawn so far: worlds by content, the runs on each (for the blueprint), each run's
    tally (for the overview), and every drawn path (a run that arrives by two PATHs is drawn once)."""

    def __init__(self, rec: rr.RecordingStream):
        self.rec = rec
        self.worlds: dict[str, WorldTab] = {}
        self.episodes = 0
        self.training_runs = 0
        self.training_steps: int | None = None  # the last step of any training curve
        self.training_curves: set[str] = set()  # the metrics some training run drew
        self.tallies: dict[str, RunTally] = {}
        self._paths: dict[str, list[np.ndarray]] = {}  # world content → the paths drawn on it
        self.duplicates = 0

    def world(self, world: World, config: SimConfig, seed: int) -> WorldTab:
        content = json.dumps(world.to_dict(), sort_keys=True)
        if content not in self.worlds:
            index = len(self.worlds)
            tab = WorldTab(root=f"/worlds/{index}", name=f"world {index}: {world.size:g} m, "
                           f"{len(world.obstacles)} cubes, seed {seed}", size=world.size)
            draw_world(self.rec, tab.root, world, config)
            self.worlds[content] = tab
        return self.worlds[content]

    def run(self, tab: WorldTab, label: str, colour: Colour, *, logged: bool, quantiles: bool = False) -> Run:
        taken = {panels.run.key for panels in tab.runs}
        key, n = style.entity_name(label), 1
        while key in taken:  # a dataset whose episodes repeat a world, or labels alike once made entity-safe
            n += 1
            key = f"{style.entity_name(label)}_{n}"
        run = Run(world=tab.root, key=key, label=label if n == 1 else f"{label} #{n}", colour=colour)
        tab.runs.append(RunPanels(run, logged=logged, quantiles=quantiles))
        return run

    def first_time(self, world: World, poses: np.ndarray) -> bool:
        """Whether this path on this world has not been drawn yet: the same positions to within a
        millimetre (an eval report rounds the poses it stores)."""
        drawn = self._paths.setdefault(json.dumps(world.to_dict(), sort_keys=True), [])
        if any(len(path) == len(poses) and np.allclose(path, poses[:, :2], rtol=0, atol=1e-3) for path in drawn):
            return False
        drawn.append(poses[:, :2])
        return True

    def tally(self, tab: WorldTab, label: str, outcome: str, path_length: float) -> None:
        self.tallies.setdefault(label, RunTally(label)).add(outcome, path_length)
        tab.outcomes.append(outcome)
        self.episodes += 1

    def draw_episodes(self, source: Episodes, colour: Colour, on_episode: Callable[[str], None]) -> None:
        for index, file in enumerate(source.files):
            log = source.read(index, DRAWN_TOPICS)
            assert log.poses is not None and log.outcomes is not None and log.path_lengths is not None
            config = log.config
            poses = np.concatenate([log.poses[:, :2], yaws(log.poses)[:, None]], axis=1)
            if not self.first_time(log.world, poses):
                self.duplicates += 1
                on_episode(f"{source.label}: {file.name} (drawn already)")
                continue
            tab = self.world(log.world, config, log.episode_seed)
            run = self.run(tab, source.label, colour, logged=True, quantiles=log.quantiles is not None)
            draw_episode(self.rec, run, log, config)
            self.tally(tab, source.label, log.outcomes[-1], float(log.path_lengths[-1]))
            on_episode(f"{source.label}: {file.name}")

    def draw_report(self, source: Report, colours: dict[str, Colour], on_episode: Callable[[str], None]) -> None:
        for episode in source.episodes:
            if not self.first_time(episode.world, episode.poses):  # also logged: the log's richer drawing stays
                self.duplicates += 1
                on_episode(f"{source.label}: {episode.policy} episode {episode.episode} (drawn already)")
                continue
            tab = self.world(episode.world, source.config, episode.seed)
            run = self.run(tab, episode.policy, colours[episode.policy], logged=False)
            draw_report_episode(self.rec, run, episode, source.config)
            self.tally(tab, episode.policy, episode.outcome, episode.path_length)
            on_episode(f"{source.label}: {episode.policy} episode {episode.episode}")

    def draw_all(self, sources: list[Source], on_episode: Callable[[str], None]) -> None:
        """Logged episodes first, then reports, then training runs (so a report's path that a log also
        holds is drawn from the log), each in the colour its PATH's position gives it."""
        colours, count = [], 0
        for source in sources:
            names = source.policies if isinstance(source, Report) else [source.label]
            colours.append({name: run_colour(count + i) for i, name in enumerate(names)})
            count += len(names)
        for source, colour in zip(sources, colours):
            if isinstance(source, Episodes):
                self.draw_episodes(source, colour[source.label], on_episode)
        for source, colour in zip(sources, colours):
            if isinstance(source, Report):
                self.draw_report(source, colour, on_episode)
        for source, colour in zip(sources, colours):
            if isinstance(source, TrainingRun):
                self.training_curves |= draw_training(self.rec, style.entity_name(source.label), source.label,
                                                      colour[source.label], source.rows)
                self.training_runs += 1
                last = max((row["step"] for row in source.rows if isinstance(row.get("step"), int)), default=0)
                self.training_steps = max(self.training_steps or 0, last)

    def overview_table(self) -> str:
        """The overview's markdown table: per run, episodes and how they ended, route over successes."""
        lines = ["| run | episodes | success | collision | timeout | route over successes (m) |",
                 "|---|---:|---:|---:|---:|---:|"]
        for tally in self.tallies.values():
            total = sum(tally.outcomes.values())
            rates = [f"{tally.outcomes[name] / total:.0%}" for name in OUTCOMES]
            route = f"{np.mean(tally.success_lengths):.2f}" if tally.success_lengths else "-"
            lines.append(f"| {tally.label} | {total} | {' | '.join(rates)} | {route} |")
        if self.duplicates:
            lines.append(f"\n{self.duplicates} episodes given twice (a report's path that a log also holds, or the "
                         "same PATH again) are drawn once.")
        return "\n".join(lines) + "\n"


def count_episodes(sources: list[Source]) -> int:
    return sum(len(s.files) if isinstance(s, Episodes) else len(s.episodes) if isinstance(s, Report) else 0
               for s in sources)


def view(paths: list[str | Path], outputs: Outputs, *, on_start: Callable[[int], None] | None = None,
         on_episode: Callable[[str], None] | None = None, open_tab: int | None = None) -> Summary:
    """Draw every PATH into one recording and send it to `outputs`; `on_start(episodes)` is called once
    the PATHs are known good, `on_episode(description)` after each episode is drawn. The viewer opens
    on the overview, or on tab `open_tab` (1 is the first world).

    A PATH that cannot be viewed raises `ViewError` before anything is written; a file that turns
    out damaged while drawing raises its `QrkitError` and leaves no half-written --save file.
    """
    sources = open_sources(paths)
    if outputs.save is not None and not outputs.save.parent.is_dir():
        raise ViewError(f"{outputs.save}: folder {outputs.save.parent} does not exist")
    if outputs.save is not None:
        output_file(outputs.save, overwrite=outputs.overwrite, option="--save")  # refuses links, keeps files
    temp = None if outputs.save is None else outputs.save.with_name(outputs.save.name + TEMP_SUFFIX)
    if temp is not None and (temp.is_symlink() or temp.exists()):
        temp.unlink()  # our temporary name: a link there goes, not its target
    if on_start is not None:
        on_start(count_episodes(sources))
    rec = rr.RecordingStream(APPLICATION_ID, send_properties=False)
    rec.set_log_time_enabled(False)  # wall-clock logging time means nothing for replayed data
    _connect(rec, outputs.spawn, temp)
    try:
        rec.send_recording_name("qrkit view " + " ".join(s.label for s in sources))
        drawing = _Drawing(rec)
        drawing.draw_all(sources, on_episode or (lambda _: None))
        if drawing.tallies:
            rec.log(OVERVIEW_TABLE, rr.TextDocument(drawing.overview_table(), media_type="text/markdown"), static=True)
        rec.send_blueprint(build_blueprint(list(drawing.worlds.values()), drawing.training_steps,
                                           drawing.training_curves, table=bool(drawing.tallies),
                                           active_tab=open_tab))
        rec.flush()
    except BaseException:
        rec.disconnect()
        if temp is not None:
            temp.unlink(missing_ok=True)
        raise
    rec.disconnect()
    if temp is not None and outputs.save is not None:
        os.replace(temp, outputs.save)  # complete: only now does it replace what was there
    return Summary(worlds=len(drawing.worlds), episodes=drawing.episodes, training_runs=drawing.training_runs)


def _connect(rec: rr.RecordingStream, spawn: bool, save: Path | None) -> None:
    sinks: list[rr.GrpcSink | rr.FileSink] = []
    if spawn:
        # The viewer binary sits beside this interpreter in a venv, which need not be on PATH.
        beside = Path(sys.executable).with_name("rerun")
        rr.spawn(connect=False, hide_welcome_screen=True, executable_path=str(beside) if beside.exists() else None,
                 recording=rec)
        sinks.append(rr.GrpcSink())
    if save is not None:
        sinks.append(rr.FileSink(save))
    rec.set_sinks(*sinks)
