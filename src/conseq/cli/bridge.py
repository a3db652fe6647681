"""``conseq bridge RUN``: one agent's deterministic policy drives a UR5e through ur_rtde.

Without ``--robot-ip`` the arm is :class:`conseq.deploy.bridge.MujocoStandIn`, the package's MuJoCo UR5e
behind ur_rtde's calls; ``--dry-run`` drives that stand-in and prints every command the bridge
would send a real arm (``moveJ`` to each episode's start, then ``servoJ`` every 2 ms), one line
each. With ``--robot-ip`` it connects with ur_rtde (``pip install -e '.[ur]'``) and moves the
real arm: read docs/deploy.md, "Before the first run on a UR5e", first.
"""

from __future__ import annotations

from pathlib import Path

import typer

from conseq.deploy.evaluation import FRESH_SEED
from conseq.run.config import MAX_SEED, ConfigError


def register(app: typer.Typer) -> None:
    @app.command(name="bridge")
    def bridge_command(
        run: Path = typer.Argument(..., help="A finished run directory (config.json, policy.pt)."),
        seed: int = typer.Option(None, help="The agent (its training seed); a run of one agent needs none."),
        episodes: int = typer.Option(1, min=1, help="Episodes to drive, one after the other."),
        episode_seed: int = typer.Option(
            FRESH_SEED, min=0, max=MAX_SEED, help="Episode i is seeded episode_seed + i (goals, starts)."
        ),
        robot_ip: str = typer.Option(
            None, "--robot-ip", help="A real arm's address (ur_rtde); else the stand-in."
        ),
        dry_run: bool = typer.Option(False, "--dry-run", help="Print each command; drive only the stand-in."),
        lookahead_time: float = typer.Option(0.05, help="servoJ lookahead_time [s], 0.03-0.2."),
        gain: float = typer.Option(500.0, help="servoJ gain, 100-2000."),
    ) -> None:
        """Drive an arm with a trained policy: the dynamic mode's command semantics over ur_rtde."""
        from conseq.cli.common import check_run
        from conseq.deploy import bridge
        from conseq.deploy.policy import TrainedPolicy

        if robot_ip is not None and dry_run:
            raise ConfigError("--dry-run never connects to an arm: give --robot-ip or --dry-run, not both")
        config = check_run(run, seed, "bridge")
        policy = TrainedPolicy(run, seed)
        try:
            bridge.check_policy(policy, config)
            bridge.check_servo_settings(lookahead_time, gain)
            if robot_ip is None:
                arm = bridge.MujocoStandIn()
                control, receive = (bridge.PrintingControl(arm) if dry_run else arm), arm
            else:
                control, receive = bridge.connect(robot_ip)
            seeds = [episode_seed + i for i in range(episodes)]
            done = bridge.drive(
                policy, config, control, receive, seeds, lookahead_time=lookahead_time, gain=gain
            )
        except bridge.BridgeError as exc:
            raise ConfigError(str(exc)) from None
        where = robot_ip or "the MuJoCo stand-in"
        for e in done:
            typer.echo(f"episode {e.seed} on {where}: success {e.success}, {e.steps} steps")
