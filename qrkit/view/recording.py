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
    /training/{return,success_rate,loss,epsilon}/<run>               scalars on train_step

"Same world" means the same world.json content. Recording contents depend on the inputs alone: no
log-time timeline, no wall-clock properties (Rerun's recording and row ids are still fresh per run,
which is how a viewer tells recordings apart).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import rerun as rr

from qrkit.config import SimConfig
from qrkit.log import messages as msg
from qrkit.sim.world import World
from qrkit.palette import run_colour
from qrkit.view import style
from qrkit.view.blueprint import RunPanels, WorldTab, build_blueprint
from qrkit.view.episode import draw_episode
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


def choose_outputs(save: str | Path | None, spawn: bool | None, environ: Mapping[str, str] = os.environ) -> Outputs:
    """Where the recording goes: `spawn` None means "a viewer if there is a display and no --save";
    with no viewer and no --save it is written to DEFAULT_SAVE, so nothing is ever drawn for nobody."""
    if spawn is None:
        spawn = save is None and bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))
    if save is None and not spawn:
        save = DEFAULT_SAVE
    return Outputs(save=None if save is None else Path(save), spawn=spawn)


@dataclass
class Summary:
    worlds: int
    episodes: int
    training_runs: int


class _Drawing:
    """What has been drawn so far: worlds by content, and the runs on each (for the blueprint)."""

    def __init__(self, rec: rr.RecordingStream):
        self.rec = rec
        self.worlds: dict[str, WorldTab] = {}
        self.episodes = 0
        self.training_runs = 0
        self._colours = 0

    def next_colour(self) -> tuple[int, int, int]:
        self._colours += 1
        return run_colour(self._colours - 1)

    def world(self, world: World, config: SimConfig, seed: int) -> WorldTab:
        content = json.dumps(world.to_dict(), sort_keys=True)
        if content not in self.worlds:
            index = len(self.worlds)
            tab = WorldTab(root=f"/worlds/{index}", name=f"world {index} (seed {seed})", size=world.size)
            draw_world(self.rec, tab.root, world, config)
            self.worlds[content] = tab
        return self.worlds[content]

    def run(self, tab: WorldTab, label: str, colour, *, logged: bool, quantiles: bool = False) -> Run:
        taken = {panels.run.key for panels in tab.runs}
        key, n = style.entity_name(label), 1
        while key in taken:  # a dataset whose episodes repeat a world, or labels alike once made entity-safe
            n += 1
            key = f"{style.entity_name(label)}_{n}"
        run = Run(world=tab.root, key=key, label=label if n == 1 else f"{label} #{n}", colour=colour)
        tab.runs.append(RunPanels(run, logged=logged, quantiles=quantiles))
        return run

    def draw(self, source: Source, on_episode: Callable[[str], None]) -> None:
        if isinstance(source, Episodes):
            colour = self.next_colour()
            for index, file in enumerate(source.files):
                log = source.read(index, DRAWN_TOPICS)
                config = log.config
                tab = self.world(log.world, config, log.episode_seed)
                run = self.run(tab, source.label, colour, logged=True, quantiles=log.quantiles is not None)
                draw_episode(self.rec, run, log, config)
                self.episodes += 1
                on_episode(f"{source.label}: {file.name}")
        elif isinstance(source, Report):
            colours = {policy: self.next_colour() for policy in source.policies}
            for episode in source.episodes:
                tab = self.world(episode.world, source.config, episode.seed)
                run = self.run(tab, episode.policy, colours[episode.policy], logged=False)
                draw_report_episode(self.rec, run, episode, source.config)
                self.episodes += 1
                on_episode(f"{source.label}: {episode.policy} episode {episode.episode}")
        elif isinstance(source, TrainingRun):
            draw_training(self.rec, style.entity_name(source.label), source.label, self.next_colour(), source.rows)
            self.training_runs += 1


def count_episodes(sources: list[Source]) -> int:
    return sum(len(s.files) if isinstance(s, Episodes) else len(s.episodes) if isinstance(s, Report) else 0
               for s in sources)


def view(paths: list[str | Path], outputs: Outputs, *, on_start: Callable[[int], None] | None = None,
         on_episode: Callable[[str], None] | None = None) -> Summary:
    """Draw every PATH into one recording and send it to `outputs`; `on_start(episodes)` is called once
    the PATHs are known good, `on_episode(description)` after each episode is drawn.

    A PATH that cannot be viewed raises `ViewError` before anything is written; a file that turns
    out damaged while drawing raises its `QrkitError` and leaves no half-written --save file.
    """
    sources = open_sources(paths)
    if outputs.save is not None and not outputs.save.parent.is_dir():
        raise ViewError(f"{outputs.save}: folder {outputs.save.parent} does not exist")
    if on_start is not None:
        on_start(count_episodes(sources))
    rec = rr.RecordingStream(APPLICATION_ID, send_properties=False)
    rec.set_log_time_enabled(False)  # wall-clock logging time means nothing for replayed data
    _connect(rec, outputs)
    try:
        rec.send_recording_name("qrkit view " + " ".join(s.label for s in sources))
        drawing = _Drawing(rec)
        for source in sources:
            drawing.draw(source, on_episode or (lambda _: None))
        rec.send_blueprint(build_blueprint(list(drawing.worlds.values()), training=drawing.training_runs > 0))
        rec.flush()
    except BaseException:
        rec.disconnect()
        if outputs.save is not None:
            outputs.save.unlink(missing_ok=True)
        raise
    rec.disconnect()
    return Summary(worlds=len(drawing.worlds), episodes=drawing.episodes, training_runs=drawing.training_runs)


def _connect(rec: rr.RecordingStream, outputs: Outputs) -> None:
    sinks = []
    if outputs.spawn:
        # The viewer binary sits beside this interpreter in a venv, which need not be on PATH.
        beside = Path(sys.executable).with_name("rerun")
        rr.spawn(connect=False, hide_welcome_screen=True, executable_path=str(beside) if beside.exists() else None,
                 recording=rec)
        sinks.append(rr.GrpcSink())
    if outputs.save is not None:
        sinks.append(rr.FileSink(outputs.save))
    rec.set_sinks(*sinks)
