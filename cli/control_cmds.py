"""``cocoa-db control-test``: response and error plots of one joint (Figs. 3.8-3.21)."""

from __future__ import annotations

import click

from cocoa_db.cli.options import FigureFile, positive


@click.command("control-test")
@click.option("--joint", "joint", required=True, help="joint name, e.g. left_elbow (cable) or left_wrist_pitch (servo)")
@click.option("--input", "input_kind", type=click.Choice(["step", "ramp", "trajectory"]), default="trajectory", show_default=True,
              help="reference input")
@click.option("--dual-loop/--single-loop", default=False, show_default=True,
              help="cable joints: dual loop (joint sensor + motor encoder) or single loop (motor encoder)")
@click.option("--mode", type=click.Choice(["auto", "ppm", "csp"]), default="auto", show_default=True,
              help="drive mode: auto = PPM for a step, CSP otherwise")
@click.option("--no-backlash", is_flag=True, help="turn the gearhead/cable backlash off")
@click.option("--rigid", is_flag=True, help="make the cable 100x stiffer")
@click.option("--transport", type=click.Choice(["loopback", "pty"]), default="pty", show_default=True,
              help="servo bus: dynamixel-sdk on a pseudo-terminal, or an in-process port")
@click.option("--ethercat", default="sim", show_default=True,
              help="EtherCAT master: sim (the in-process segment) or soem:IFACE (SOEM on a network interface: "
                   "`cocoa-db fieldbus emulate` or real EPOS3 drives on the other end)")
@click.option("--watchdog", "watchdog", type=positive(60.0), default=0.1, show_default=True,
              help="the drives' sync-manager watchdog, s (a loaded host running the emulator may need more)")
@click.option("-o", "--output", "output", type=FigureFile(), default=None, help="write the plot here (PNG)")
def control_test(joint, input_kind, dual_loop, mode, no_backlash, rigid, transport, ethercat, watchdog, output):
    """Run a step, ramp or smooth trajectory on one joint through the simulated fieldbus and
    print the % RMS tracking error (of the demand's range); plot response and error."""
    from cocoa_db.control.controller import Controller, ControllerConfig, reference_input
    from cocoa_db.errors import InvalidInput
    from cocoa_db.fieldbus.faults import BusFault
    from cocoa_db.robot import load_robot

    from cocoa_db.validate import check_number

    check_number("--watchdog", watchdog, positive=True)
    robot = load_robot()
    specs = {s.name: s for s in Controller(robot).specs}
    if joint not in specs:
        raise click.BadParameter(f"{joint!r} is not an actuated joint; choose from {', '.join(specs)}", param_hint="--joint")
    spec = specs[joint]
    if mode == "auto":
        mode = "ppm" if input_kind == "step" else "csp"
    cfg = ControllerConfig(mode=mode, dual_loop=dual_loop, backlash=not no_backlash, elasticity=not rigid,
                           servo_transport=transport, watchdog_timeout=watchdog)
    mid = 0.5 * (spec.lower + spec.upper) if spec.lower > -1e9 else 0.0
    traj = reference_input(input_kind, spec, q0=mid)
    if ethercat != "sim" and spec.kind != "servo":
        mid = None  # the drives on a wire are where they are: start there
    ctl = Controller(robot, cfg, q0={joint: mid} if mid is not None else None, ethercat=ethercat)
    try:
        ctl.start()
        if mid is None:
            traj = reference_input(input_kind, spec, q0=float(ctl.current_positions()[ctl.names.index(joint)]))
        log = ctl.execute(traj)
    except (BusFault, InvalidInput) as exc:
        raise click.ClickException(str(exc)) from None
    finally:
        ctl.close()
    j = log.column(joint)
    loop = "servo" if spec.kind == "servo" else ("dual loop" if dual_loop and spec.kind == "bowden" else "single loop")
    how = "goal SYNC_WRITE every 10 ms" if spec.kind == "servo" else mode.upper()
    rms = log.rms_error(joint)
    click.echo(f"{joint} ({spec.kind}, {loop}, {how}), {input_kind}: RMS tracking error {rms:.6g} "
               f"({log.rms_percent(joint):.4f} % of the demand range), measured over the bus "
               f"{log.rms_error(joint, truth=False):.6g}; max |error| {abs(log.error(joint)).max():.6g}")
    if output:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        unit = "m" if spec.kind == "torso" else "rad"
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        ax1.plot(log.t, log.demand[:, j], label="demand")
        ax1.plot(log.t, log.true[:, j], label="joint (true)")
        ax1.plot(log.t, log.actual[:, j], label="measured", lw=0.8, ls="--")
        if spec.kind != "servo":
            ax1.plot(log.t, log.motor[:, j], label="motor side", lw=0.8, ls=":")
        ax1.set_ylabel(f"position [{unit}]")
        ax1.set_title(f"{joint}: {input_kind} response ({loop}, {how})")
        ax1.legend(loc="best")
        ax2.plot(log.t, log.error(joint), color="C3")
        ax2.set_ylabel(f"error [{unit}]")
        ax2.set_xlabel("time [s]")
        ax2.set_title(f"tracking error: RMS {rms:.3g} {unit} ({log.rms_percent(joint):.3f} %)")
        fig.tight_layout()
        fig.savefig(output, dpi=110)
        plt.close(fig)
        click.echo(f"wrote {output}")
