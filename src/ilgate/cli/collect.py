"""`ilgate collect`: scripted demonstrations in robosuite (lift, square) or lerobot's ALOHA simulation
(aloha_transfer_cube), written as a LeRobotDataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilgate.cli.common import JsonOpt, WorkersOpt, emit, parallel_from, show_progress
from ilgate.sim.collect import collect as run


def _names(value: str | None) -> list[str] | None:
    return None if value is None else [v for v in value.split(",")]


def collect(
    task: Annotated[str, typer.Option("--task", help="lift | square (NutAssemblySquare: nut onto peg) | "
                                      "aloha_transfer_cube (gym-aloha, bimanual; camera top at 48x64 "
                                      "unless --cameras).")],
    episodes: Annotated[int, typer.Option("--episodes", help="Number of episodes (failures are kept).")],
    out: Annotated[Path, typer.Option("--out", help="New dataset folder (must not exist or be empty).")],
    seed: Annotated[int, typer.Option("--seed", help="Seed of episode 0; episode i uses seed + i.")] = 0,
    operators: Annotated[
        str | None,
        typer.Option(
            "--operators", metavar="A,B", help="Operator styles to cycle over (default: all the task has)."
        ),
    ] = None,
    epochs: Annotated[
        str | None,
        typer.Option(
            "--calibration-epochs", metavar="E,F", help="Calibration epochs to cycle over (default: all)."
        ),
    ] = None,
    scenes: Annotated[
        str | None, typer.Option("--scenes", metavar="S,T", help="Scenes to cycle over (default: all).")
    ] = None,
    noise: Annotated[
        float,
        typer.Option(
            "--noise",
            metavar="SIGMA",
            help="DART: σ of Gaussian noise on the executed action's pose part "
            "(normalised units); the recorded action stays clean.",
        ),
    ] = 0.0,
    controller: Annotated[
        str | None,
        typer.Option(
            "--controller",
            help="Action space: osc_pose (normalised pose deltas + gripper; the default) or joint_position "
            "(absolute Panda joint targets in rad + gripper).",
        ),
    ] = None,
    cameras: Annotated[
        str | None,
        typer.Option(
            "--cameras",
            metavar="NAME[:HxW],…",
            help="Render these cameras each control tick and store them as video features "
            "(robosuite names, e.g. agentview:84x84,robot0_eye_in_hand; default size 84x84; "
            "ALOHA: one camera, default top:48x64).",
        ),
    ] = None,
    workers: WorkersOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Collect scripted expert episodes (operators, calibration epochs, scenes cycle)."""
    summary = run(task, episodes, seed, out, progress=show_progress(), operators=_names(operators),
                  epochs=_names(epochs), scenes=_names(scenes), noise=noise, parallel=parallel_from(workers),
                  controller=controller, cameras=cameras)
    ops = ", ".join(f"{op} {v['successes']}/{v['episodes']}" for op, v in summary["per_operator"].items())
    text = (
        f"Collected {summary['episodes']} {task} episodes ({summary['frames']} frames, "
        f"{summary['controller']}) into "
        f"{summary['out']}\n"
        f"success {summary['successes']}/{summary['episodes']} ({ops}); "
        f"{summary['wall_s']:.1f} s, {summary['frames_per_s']:.0f} frames/s"
        + (f"; DART noise σ {summary['noise']:g}" if summary["noise"] else "")
        + "".join(f"\ncamera {c['name']} {c['height']}x{c['width']} ({c['encoding'].get('codec', '?')})"
                  for c in summary["cameras"])
    )
    emit(as_json, summary, text)


def register(app: typer.Typer) -> None:
    app.command("collect")(collect)
