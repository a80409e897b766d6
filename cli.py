"""The dynswitch command line. Thin: each command parses, calls the library, prints."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import click

from . import __version__
from .schemas.errors import DynswitchError


class _Group(click.Group):
    """Turns the library's errors into one-line messages and a non-zero exit."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except DynswitchError as e:
            raise click.ClickException(str(e)) from None
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="dynswitch")
def main() -> None:
    """Capture, replay and learn adaptive switching for myoelectric prostheses.

    Every signal of the rig is recorded to MCAP; learning, evaluation and viewing are
    deterministic replays of those files.
    """


def _order_option(value: str) -> tuple[str, ...]:
    from .schemas.catalogue import JOINTS, parse_order

    try:
        return tuple(JOINTS[i] for i in parse_order(value))
    except ValueError as e:
        raise click.BadParameter(str(e)) from None


@main.command()
@click.option(
    "--rig",
    type=click.Choice(["sim"]),
    default="sim",
    show_default=True,
    help="Which rig to record from: 'sim' is the simulated MTT arm, task and user.",
)
@click.option(
    "--trials",
    type=click.IntRange(1, 999),
    default=1,
    show_default=True,
    help="Number of trials to record, one file each.",
)
@click.option(
    "--first-trial",
    type=click.IntRange(1, 999),
    default=1,
    show_default=True,
    help="Number of the first trial (files are trial-NN.mcap).",
)
@click.option(
    "--seed",
    type=int,
    default=0,
    show_default=True,
    help="Seed of the simulated rig; the same seed gives byte-identical files.",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Directory for the recordings.",
)
@click.option(
    "--order",
    default="elbow,wrist,hand,shoulder",
    show_default=True,
    help="Fixed switching list the user walks with the switch channel.",
)
@click.option("--realtime", is_flag=True, help="Pace the loop at 50 Hz on the wall clock.")
@click.option(
    "--duration",
    "duration_s",
    type=click.FloatRange(0.02, 86400.0),
    default=None,
    help="End each trial after this many seconds of rig time, even if balls remain.",
)
@click.option("--subject", default="sim-subject", show_default=True, help="Subject id.")
@click.option(
    "--session", "session_name", default="sim-session", show_default=True, help="Session id."
)
@click.option(
    "--jobs",
    type=click.IntRange(1, 64),
    default=None,
    help="Trials recorded in parallel (default: one per core; 1 with --realtime).",
)
@click.option("--force", is_flag=True, help="Overwrite existing recordings.")
def record(
    rig: str,
    trials: int,
    first_trial: int,
    seed: int,
    out_dir: Path,
    order: str,
    realtime: bool,
    duration_s: float | None,
    subject: str,
    session_name: str,
    jobs: int | None,
    force: bool,
) -> None:
    """Record trials to OUT/trial-NN.mcap (one MCAP file per trial).

    \b
    Example:
      dynswitch record --rig sim --trials 10 --seed 7 --out data/
    """
    from .capture.config import RecordConfig
    from .capture.session import record_sim_trials

    order_t = _order_option(order)
    configs = [
        RecordConfig(
            rig=rig,
            seed=seed,
            trial=first_trial + i,
            subject=subject,
            session=session_name,
            duration_s=duration_s,
            order=order_t,
            realtime=realtime,
            fsync=realtime,
        )
        for i in range(trials)
    ]
    if jobs is None:
        jobs = 1 if realtime else min(trials, os.cpu_count() or 1)
    done: list[tuple[str, Any]] = []
    with click.progressbar(length=trials, label="recording", file=sys.stderr) as bar:

        def on_trial(path: str, res: Any) -> None:
            done.append((path, res))
            bar.update(1)

        record_sim_trials(configs, out_dir, force=force, jobs=jobs, on_trial=on_trial)
    for path, res in done:
        click.echo(
            f"{path}: {res.steps} steps ({res.steps / 50:.1f} s), {res.balls} balls, "
            f"{res.presses} switch presses, {res.reason}"
        )


@main.command()
@click.argument("files", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON list for scripts.")
def info(files: tuple[Path, ...], as_json: bool) -> None:
    """Describe recordings: duration, steps, topics, EMG samples and gaps, metadata."""
    from .replay.info import describe

    out = [describe(f) for f in files]
    if as_json:
        click.echo(json.dumps(out, indent=2, sort_keys=True))
        return
    for d in out:
        click.echo(_format_info(d))


def _format_info(d: dict[str, Any]) -> str:
    lines = [
        f"{d['path']}",
        f"  duration   {d['duration_s']:.2f} s, {d['steps']} steps, {d['size_bytes']:,} bytes, "
        f"{d['chunks']} chunks",
    ]
    meta = d["metadata"].get("dynswitch", {})
    if meta:
        lines.append(
            f"  trial      {meta.get('trial', '?')} of {meta.get('subject', '?')} "
            f"({meta.get('rig', '?')} rig, seed {meta.get('seed', '?')}, "
            f"{meta.get('switching', '?')} order {meta.get('switching_order', '?')})"
        )
        lines.append(
            f"  software   dynswitch {meta.get('software_version', '?')}, "
            f"schema v{meta.get('schema_version', '?')}"
        )
    lines.append("  topics")
    for t, ti in d["topics"].items():
        rate = f"{ti['rate_hz']:.2f} Hz" if ti["rate_hz"] else "-"
        lines.append(f"    {t:<20} {ti['messages']:>7} msgs  {rate:>10}  {ti['schema']}")
    if d["emg_rate_hz"]:
        lines.append(
            f"  emg        {d['emg_samples']} samples per channel at {d['emg_rate_hz']:.0f} Hz "
            f"({', '.join(d['emg_channels'])}), {d['emg_gaps']} gaps"
        )
    if d["damaged"]:
        lines.append("  DAMAGED    " + "; ".join(d["problems"]))
        lines.append(f"             run `dynswitch recover {d['path']} FIXED.mcap`")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
