"""``cadelac sim-server``: franky-sim's FR3 on loopback with a physical payload on its hand."""

from __future__ import annotations

from typing import Annotated

import typer

from cadelac_cli.common import cli_errors, console


def sim_server_command(
    payload_mass: Annotated[
        float, typer.Option(help="Payload at start (kg), in [0, 10] (0: the bare hand).")
    ] = 0.0,
    payload_com: Annotated[
        tuple[float, float, float],
        typer.Option(
            help="Payload centre X Y Z (m) in the hand frame (fr3_hand), within 0.5 m of it."
        ),
    ] = (0.0, 0.0, 0.0),
    payload_radius: Annotated[
        float,
        typer.Option(
            help="Radius (m) of the solid sphere that gives the payload's inertia "
            "(2/5 m r²), in (0, 0.2]."
        ),
    ] = 0.04,
    host: Annotated[
        str,
        typer.Option(
            help="IPv4 loopback address to serve on: libfranka's ports 1337/1338 (fixed by "
            "libfranka) and the control channel. Deploy with --robot pylibfranka://HOST."
        ),
    ] = "127.0.0.1",
    port: Annotated[
        int,
        typer.Option(
            help="Control channel port, in [1024, 65535]: deploy --sim-control HOST:PORT "
            "changes the payload through it at the reference's events."
        ),
    ] = 13370,
    realtime: Annotated[
        bool, typer.Option(help="Pace the simulation to 1 kHz of wall time.")
    ] = True,
) -> None:
    """Serve franky-sim's MuJoCo FR3 with a payload welded to its hand, until Ctrl-C / SIGTERM.

    The payload is physical only: the robot's model (and its gravity compensation) is never
    told about it, as with an unknown object on a real arm. Exit codes: 0 stopped by a
    signal; 2 a bad input or a port in use, refused before anything starts.
    """
    from cadelac.deploy.sim_server import SimServerConfig, run_sim_server

    with cli_errors():
        cfg = SimServerConfig(
            host=host,
            port=port,
            payload_mass=payload_mass,
            payload_com=payload_com,
            payload_radius=payload_radius,
            realtime=realtime,
        )

        def ready(description: str) -> None:
            # Tests and scripts wait for this line; flush so a pipe sees it at once.
            typer.echo(f"sim-server ready: {description}")

        run_sim_server(cfg, ready)
        console.print("sim-server stopped")


def register(app: typer.Typer) -> None:
    app.command("sim-server")(sim_server_command)
