"""The text the commands print: tables and one-line summaries of the library's reports."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the library loads only when a command runs, so that --help stays fast
    from qrkit.eval.report import EvalReport
    from qrkit.eval.reward_audit import AuditResult
    from qrkit.log.validate.reports import DatasetReport, EpisodeReport, TopicStats
    from qrkit.train.summary import RunSummary


def run_summary(summary: RunSummary) -> str:
    checkpoint = summary.checkpoint or "none yet"
    if summary.checkpoint and not summary.checkpoint_present:
        checkpoint += " (missing)"
    total = sum(summary.outcomes.values())
    lines = [f"{summary.root}: qrkit training run, {summary.step} of {summary.steps} steps "
             f"({summary.step / summary.steps:.0%}), last checkpoint {checkpoint}",
             f"episodes: {total}" + (" (" + ", ".join(f"{name} {n}" for name, n in summary.outcomes.items()) + ")"
                                      if total else "")]
    names = sorted({name for stretch in summary.stretches for name in stretch.outcomes})
    if names:
        lines.append(f"{'steps':<24}{'episodes':>9}" + "".join(f"{name:>11}" for name in names))
        for stretch in summary.stretches:
            shares = "".join(f"{stretch.outcomes.get(name, 0) / stretch.episodes:>11.1%}" if stretch.episodes
                             else f"{'-':>11}" for name in names)
            lines.append(f"{f'{stretch.start}-{stretch.end}':<24}{stretch.episodes:>9}{shares}")
    if summary.data is not None:
        data = summary.data
        more = f" and {data['more_datasets']} more" if data["more_datasets"] else ""
        lines.append(f"data: {data['transitions']} transitions in {data['episodes']} episodes of "
                     f"{', '.join(data['datasets'])}{more}; the replay kept {data['kept']}"
                     + ("" if data["kept"] == data["transitions"] else " (the newest: the replay is a ring of "
                        "agent.replay_size)"))
    if summary.latest:
        lines.append(f"latest (step {summary.latest['step']}): {train_status(summary.latest)}")
    if summary.evaluations:
        lines.append("held-out success by step: " + ", ".join(
            f"{e['step']} {e['success_rate']:.0%}" for e in summary.evaluations[-12:]))
        lines.append(f"latest evaluation: {eval_status(summary.evaluations[-1])}")
    if summary.held_out:
        lines.append(f"latest {held_out_status(summary.held_out)}")
    if summary.skipped:
        lines.append(f"note: {summary.skipped} rows of metrics.jsonl left out (not rows qrkit writes)")
    return "\n".join(lines)


def dataset_summary(report: DatasetReport) -> str:
    rate = "n/a" if report.success_rate is None else f"{report.success_rate:.0%}"
    lines = [
        f"{report.root}: qrkit dataset, {report.episodes} episodes, {report.steps} steps, {report.bytes / 1e6:.2f} MB",
        "outcomes: " + ", ".join(f"{name} {count}" for name, count in report.outcomes.items())
        + f" (success rate {rate})",
    ]
    return "\n".join(lines + topic_lines(report.topics))


def episode_summary(report: EpisodeReport) -> str:
    size = "?" if report.size is None else f"{report.size / 1e3:.1f} kB"
    duration = "" if report.end_ns is None else f", {report.end_ns / 1e9:.1f} s sim time"
    lines = [
        f"{report.path}: episode {report.episode}, seed {report.episode_seed}, {report.steps} steps, "
        f"outcome {report.outcome}, {size}{duration}",
        f"profile {report.profile}, library {report.library}, {report.message_count} messages "
        f"in {report.chunk_count} chunks",
    ]
    return "\n".join(lines + topic_lines(report.topics))


def topic_lines(topics: dict[str, TopicStats]) -> list[str]:
    lines = ["topics:"]
    width = max((len(topic) for topic in topics), default=0)
    kind = max((len(stats.type) for stats in topics.values()), default=0)
    for topic, stats in topics.items():
        lines.append(f"  {topic:<{width}}  {stats.type:<{kind}}  {stats.message_encoding:<5} {stats.count:>7}")
    return lines


def train_status(row: dict) -> str:
    """success, loss, Q and ε of a `train` row, whichever it has; a value not yet known is '-'."""
    def shown(key: str, form: str) -> str:
        value = row.get(key)
        return "-" if value is None or value != value else format(value, form)

    parts = [f"success {shown('success_rate', '.0%')} (last 100 episodes)", f"loss {shown('loss', '.3g')}"]
    if "q_mean" in row:  # runs from before Q was logged lack it
        bound = row.get("q_bound")
        parts.append(f"Q {shown('q_mean', '.3g')}" + ("" if bound is None else
                     f" ({shown('q_above_bound', '.0%')} of rows above the bound {bound:.3g})"))
    if isinstance(row.get("feature_norm"), dict):  # the interval's last batch
        parts.append(f"dead units {shown('dead_units', '.0%')}, |features| "
                     + " ".join(f"{name} {value:.3g}" for name, value in row["feature_norm"].items()))
    if "epsilon" in row:  # offline runs have no ε
        parts.append(f"eps {shown('epsilon', '.2f')}")
    return ", ".join(parts)


def eval_status(row: dict) -> str:
    """A run's evaluation row (kind 'eval') in a few words."""
    loops = row.get("loop_rate")
    return (f"held-out success {row['success_rate']:.0%} at step {row['step']} ({row['episodes']} worlds, greedy; "
            f"collisions {row['collision_rate']:.0%}, timeouts {row['timeout_rate']:.0%}"
            + ("" if loops is None else f", loops {loops:.0%}") + ")")


def held_out_status(row: dict) -> str:
    """A run's row of signals on held-out logs (kind 'held_out') in a few words."""
    value, td = row.get("initial_value"), row.get("td_error")
    return (f"on {row['transitions']} held-out logged transitions at step {row['step']}: TD error "
            + ("-" if td is None or td != td else f"{td:.3g}") + f", logged action taken {row['action_agreement']:.0%}"
            + ("" if value is None else f", initial-state value {value:.3g}"))


def audit_table(result: AuditResult) -> str:
    reward, world = result.config.reward, result.config.world
    floor = result.penalised_floor
    lines = [
        f"reward audit: {result.episodes} held-out worlds (seed {result.seed}), gamma {result.gamma:g}",
        f"obstacle term {reward.obstacle_penalty:g} {reward.obstacle_mode} within {reward.obstacle_distance:g} m of "
        f"{'cubes and walls' if reward.walls_are_obstacles else 'cubes'}; {world.num_obstacles} cubes in "
        f"{world.size:g} m x {world.size:g} m",
        f"floor under the obstacle penalty: {floor['counted']:.0%} (cubes' zones {floor['cubes']:.0%}, "
        f"walls' {floor['walls']:.0%})",
        "",
    ]
    header = (f"{'driver':<14} {'success':>7} {'collision':>9} {'G':>7} {'R':>7} {'G | success':>11} "
              f"{'R | success':>11} {'G<0 | success':>13} {'steps':>6} {'charges':>7}")
    lines += [header, "-" * len(header)]
    for d in result.drivers:
        lines.append(
            f"{d.driver:<14} {d.success_rate:>7.0%} {d.collision_rate:>9.0%} {d.discounted_return:>7.2f} "
            f"{d.undiscounted_return:>7.2f} {number(d.success_discounted_return, 11)} "
            f"{number(d.success_undiscounted_return, 11)} {percent(d.negative_share, 13)} "
            f"{number(d.steps_per_success, 6)} {number(d.obstacle_charges_per_success, 7)}")
    lines.append("(G: discounted return, R: undiscounted; '| success': over successful episodes; G<0: share of "
                 "successes that earn less than standing still in open space; steps and charges per success, "
                 "charges being the steps the obstacle term was charged on)")
    unplanned = max(d.unplanned for d in result.drivers)
    if unplanned:
        lines.append(f"no route exists on {unplanned} of {result.episodes} worlds: the oracles' failures there are "
                     "the world's, not the reward's")
    return "\n".join(lines)


def percent(value: float, width: int) -> str:
    return f"{'-':>{width}}" if value != value else f"{value:>{width}.0%}"


SUMMARY_COLUMNS = ("success_rate", "collision_rate", "timeout_rate", "loop_rate", "steps", "route_length",
                   "avoidance_path", "pace", "spl", "return")
"""The eval table's metrics (`qrkit.eval.metrics`), after the episodes; rounds and goals follow with a budget."""


def summary_table(report: EvalReport) -> str:
    """One row per policy; route and avoidance path are over successful episodes."""
    from qrkit.eval.metrics import BY_NAME

    budget = report.step_budget is not None
    metrics = [BY_NAME[name] for name in SUMMARY_COLUMNS + (("rounds", "goals") if budget else ())]
    widths = [max(len(metric.column), 7) for metric in metrics]
    width = max(10, *(len(name) for name in report.names))
    header = f"{'policy':<{width}} {'episodes':>8} " + " ".join(
        f"{metric.column:>{w}}" for metric, w in zip(metrics, widths))
    lines = [header, "-" * len(header)]
    for name in report.names:
        aggregate = report.aggregate[name]
        lines.append(f"{name:<{width}} {aggregate.episodes:>8} " + " ".join(
            f"{metric.format(metric.of(aggregate)):>{w}}" for metric, w in zip(metrics, widths)))
    lines.append("(loop: timeouts that ended standing still or turning in place on one action; trained agents "
                 + (f"{report.epsilon}-greedy)" if report.epsilon else "greedy)"))
    if budget:
        lines.append(f"(rounds and goals: within {report.step_budget} steps driven back to back)")
    return "\n".join(lines)


def number(value: float | None, width: int) -> str:
    return f"{'-':>{width}}" if value is None or value != value else f"{value:>{width}.2f}"
