"""``cocoa-db pvfc`` and ``cocoa-db hic``: base contour tracking under PVFC and the arm's HIC."""

from __future__ import annotations

import json

import click

from cocoa_db.cli.options import OutputDir, json_option, number, positive


@click.command("pvfc")
@click.option("--contour", "contour_spec", default="ellipse", show_default=True,
              help="'ellipse', 'figure8', or a CSV file of x,y points (m; closed if the last point repeats the first).")
@click.option("-o", "--output", "out_dir", required=True, type=OutputDir(),
              help="Directory for the PNGs of Figs. 3.24 and 3.26-3.31.")
@click.option("--duration", default=50.0, show_default=True, type=positive(3600.0), help="Simulated time, s.")
@click.option("--dt", default=0.002, show_default=True, type=number(1e-6, 0.1), help="Integration step, s.")
@click.option("--damping", default=2.0, show_default=True, type=number(0.0, 1e4),
              help="Viscous damping of the damped run (Fig. 3.31), N s/m.")
@click.option("--yaw-damping", default=0.2, show_default=True, type=number(0.0, 1e4),
              help="Yaw damping of the damped run, N m s/rad.")
@click.option("--speed", default=0.4, show_default=True, type=positive(100.0), help="Tangential field speed v, m/s.")
@click.option("--energy", default=20.0, show_default=True, type=positive(1e6), help="Augmented field energy E_bar, J.")
@click.option("--heading", type=click.Choice(["tangent", "fixed"]), default="tangent", show_default=True,
              help="Base heading reference along the contour.")
@json_option("Print the run summaries as JSON.")
def pvfc(contour_spec, out_dir, duration, dt, damping, yaw_damping, speed, energy, heading, as_json):
    """Track a contour with passive velocity field control and plot Figs. 3.24, 3.26-3.31.

    Two runs with the external-force windows of Section 3.5 (tangential 1-7 s, negative
    tangential 15-17 s, normal 30-36 s): one without damping (Figs. 3.24-3.30) and one with
    damping (Fig. 3.31).
    """
    from cocoa_db.contour import make_contour
    from cocoa_db.control.pvfc import PVFCConfig, SimulationConfig, save_figures, simulate

    contour = make_contour(contour_spec)
    name = contour_spec if contour_spec in ("ellipse", "figure8") else click.format_filename(contour_spec)
    cfg = PVFCConfig(speed=speed, energy=energy, heading=heading)
    free = simulate(contour, cfg, SimulationConfig(duration=duration, dt=dt), contour_name=name)
    damped = simulate(contour, cfg, SimulationConfig(duration=duration, dt=dt, damping=damping,
                                                     yaw_damping=yaw_damping), contour_name=name)
    paths = save_figures(free, damped, out_dir)
    summaries = {"undamped": free.summary(), "damped": damped.summary(), "figures": paths}
    if as_json:
        click.echo(json.dumps(summaries, indent=2))
        return
    for label, res in (("undamped", free), ("damped", damped)):
        s = res.summary()
        click.echo(
            f"{label:9s}: K {s['kinetic_energy_start_J']:.4f} -> {s['kinetic_energy_end_J']:.4f} J, "
            f"work {s['external_work_J']:+.4f} J, dissipated {s['dissipated_J']:.4f} J, "
            f"controller work {s['controller_work_J']:+.1e} J, energy-balance error {s['passivity_error_relative']:.1e} "
            f"(relative), contour error max {1e3 * s['max_contour_error_m']:.2f} mm, final "
            f"{1e3 * s['final_contour_error_m']:.4f} mm"
        )
    for num, p in paths.items():
        click.echo(f"Fig. {num}: {p}")


@click.command("hic")
@click.option("--m1", required=True, type=positive(1e4), help="Effective robot mass, kg.")
@click.option("--m2", default=4.0, show_default=True, type=positive(1e4), help="Head mass, kg.")
@click.option("--k", "k", required=True, type=positive(1e9), help="Contact stiffness, N/m.")
@click.option("--v", "v", required=True, type=positive(100.0), help="Robot speed at impact, m/s.")
@click.option("--dt-max", default=0.015, show_default=True, type=positive(1.0), help="HIC window bound, s (0.015 = HIC_15).")
@click.option("--numeric/--no-numeric", default=True, show_default=True,
              help="Also simulate the impact and maximise eq. 2.4 numerically.")
@json_option("Print the result as JSON.")
def hic(m1, m2, k, v, dt_max, numeric, as_json):
    """Head Injury Criterion of a mass-spring-mass impact (Section 2.1.4, eq. 2.4-2.12)."""
    from cocoa_db.control.hic import hic_closed_form, hic_numeric_impact

    r = hic_closed_form(m1, m2, k, v, dt_max)
    out = r.as_dict()
    if numeric:
        num = hic_numeric_impact(m1, m2, k, v, dt_max)
        out["numeric"] = {
            "hic": num["hic"], "t1": num["t1"], "t2": num["t2"], "hic_pub": num["hic_pub"],
            "contact_end": num["contact_end"],
            "relative_difference": num["hic"] / r.hic - 1.0,
            "hic_pub_relative_difference": num["hic_pub"] / r.hic_pub - 1.0,
        }
    if as_json:
        click.echo(json.dumps(out, indent=2))
        return
    ms = f"{1e3 * dt_max:g}"
    click.echo(f"impact: m1 = {r.m1:g} kg, m2 = {r.m2:g} kg, k = {r.k:g} N/m, v1 = {r.v:g} m/s")
    click.echo(f"omega = {r.omega:.4f} rad/s, duration pi/omega = {1e3 * r.duration:.3f} ms, "
               f"peak head acceleration A = {r.amplitude_g:.4f} g")
    click.echo(f"alpha = {r.alpha:.4f} (alpha* = {r.alpha_star:.4f})")
    click.echo(f"HIC_{ms} (eq. 2.7-2.8)          = {r.hic:.6g} s")
    click.echo(f"HIC_{ms} short-impact (eq. 2.11) = {r.hic_short:.6g} s")
    click.echo(f"HIC_pub (eq. 2.12)              = {r.hic_pub:.6g} m^2.5 s^-4")
    if numeric:
        n = out["numeric"]
        click.echo(f"numeric HIC_{ms} = {n['hic']:.6g} s over [{1e3 * n['t1']:.3f}, {1e3 * n['t2']:.3f}] ms "
                   f"({100 * n['relative_difference']:+.4f}% vs eq. 2.7); numeric HIC_pub = {n['hic_pub']:.6g} "
                   f"({100 * n['hic_pub_relative_difference']:+.4f}%)")
    click.echo(("note: " if r.short_impact_valid else "WARNING: ") + r.notes)
