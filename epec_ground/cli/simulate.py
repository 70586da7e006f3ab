"""``epec-simulate``: the paper's simulation (§4.2, Table III, Figure 9) and a synthetic rover.

Subcommands::

    epec-simulate at-target [--seed N] [--members 100] [--set NAME]... [--omit KIND]... [--json]
    epec-simulate locality --out DIR [--seed N] [--members 100] [--spacing 0.10] [--set NAME]...
    epec-simulate sol --out DIR --seed N [--targets K] [--set combined1] [--sol S]
                  [--vehicle MER1] [--conditions clean|mixed] [--truth FILE] [--omit KIND]
    epec-simulate sol --out DIR --scenario fixtures/scenarios/demo.yaml
    epec-simulate execute UPLINK... --truth FILE --out DIR [--sol S] [--json]

Results go to stdout (a rich table, or JSON with ``--json``); problems go to stderr as one
line naming the file and the reason. Exit status: 0 done, 2 bad usage or unreadable input.
"""

from __future__ import annotations

from pathlib import Path

import click

from epec_ground import __version__
from epec_ground.arm.vehicles import MER_VEHICLES
from epec_ground.cli._common import (
    HELP_SETTINGS,
    command,
    exit_status_help,
    make_console,
    run_guarded,
    to_json,
)
from epec_ground.sim.perturb import ERROR_KINDS

_SET_NAMES = ["arm1", "arm2", "arm3", "camera1", "camera2", "camera3", "combined1",
              "combined2", "combined3"]


EXIT_STATUSES = exit_status_help("0  done", "2  bad usage or input that cannot be read")


@click.group(context_settings=HELP_SETTINGS, epilog=EXIT_STATUSES)
@click.version_option(__version__, "--version", prog_name="epec-simulate",
                      message="%(prog)s %(version)s")
def main():
    """The paper's simulation environment (§4.2) and a synthetic rover."""


# ---------------------------------------------------------------------------------------------
# at-target (Table III)
# ---------------------------------------------------------------------------------------------


def _sets_with_omissions(names, omit):
    from epec_ground.sim.perturb import TABLE_II, without

    return [without(TABLE_II[name], omit) for name in names]


@command("epec-simulate at-target", EXIT_STATUSES, group=main, cmd_name="at-target")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the draws.")
@click.option("--members", type=click.IntRange(min=1), default=100, show_default=True,
              help="Members per error set (paper: 100).")
@click.option("--set", "set_names", multiple=True, type=click.Choice(_SET_NAMES),
              help="Error set(s) of Table II (default: all nine).")
@click.option("--omit", multiple=True, type=click.Choice(list(ERROR_KINDS)),
              help="Leave one kind of error out of every set (ablation; repeatable).")
@click.option("--vehicle", default="MER1", show_default=True, help="Flight arm: MER1 or MER2.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON on stdout.")
def at_target_command(seed, members, set_names, omit, vehicle, as_json):
    """Paper Table III: EPEC with the correction computed at the target itself."""

    def run():
        from epec_ground.sim.experiments import AT_TARGET_POSITION_M, at_target, mer_models
        from epec_ground.sim.perturb import set_generator

        models = mer_models(vehicle)
        rows = [at_target(models, es, members, set_generator(seed, name))
                for name, es in zip(set_names or _SET_NAMES,
                                    _sets_with_omissions(set_names or _SET_NAMES, omit))]
        if as_json:
            click.echo(to_json([r.to_dict() for r in rows]))
            return 0
        from rich.table import Table

        table = Table(title=f"EPEC at target (paper Table III), target "
                            f"{list(AT_TARGET_POSITION_M)} m, seed {seed}"
                            + (f", omitting {', '.join(omit)}" if omit else ""))
        for header in ("set", "members", "uncorrected mm (mean ± std)", "paper",
                       "corrected mm (mean ± std)", "paper"):
            table.add_column(header, justify="left" if header == "set" else "right")
        for r in rows:
            paper = r.paper_mm or (float("nan"),) * 4
            table.add_row(r.label, str(r.members),
                          f"{r.uncorrected_mean_mm:.2f} ± {r.uncorrected_std_mm:.2f}",
                          f"{paper[0]:g} ± {paper[1]:g}",
                          f"{r.corrected_mean_mm:.3f} ± {r.corrected_std_mm:.3f}",
                          f"{paper[2]:g} ± {paper[3]:g}")
        make_console().print(table)
        return 0

    run_guarded("epec-simulate at-target", run,
                json_error=(lambda message: {"error": message}) if as_json else None)


# ---------------------------------------------------------------------------------------------
# locality (Figure 9)
# ---------------------------------------------------------------------------------------------


@command("epec-simulate locality", EXIT_STATUSES, group=main, cmd_name="locality")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("."),
              show_default=True, help="Folder for locality.png and locality.csv.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--members", type=click.IntRange(min=1), default=100, show_default=True)
@click.option("--spacing", "spacing_m", type=click.FloatRange(min=0.02), default=0.10,
              show_default=True, help="Target grid spacing in metres.")
@click.option("--set", "set_names", multiple=True, type=click.Choice(_SET_NAMES),
              help="Error set(s) (default: all nine).")
@click.option("--omit", multiple=True, type=click.Choice(list(ERROR_KINDS)),
              help="Leave one kind of error out of every set (ablation; repeatable).")
@click.option("--vehicle", default="MER1", show_default=True)
@click.option("--json", "as_json", is_flag=True, help="Print the fits as JSON on stdout.")
def locality_command(out_dir, seed, members, spacing_m, set_names, omit, vehicle, as_json):
    """Paper Figure 9: final error against distance from where the correction was computed."""

    def run():
        from epec_ground.sim.experiments import figure_9, mer_models
        from epec_ground.sim.figures import write_locality

        models = mer_models(vehicle)
        workspace, curves = figure_9(models, seed=seed, members=members,
                                     sets=list(set_names) or None, spacing_m=spacing_m,
                                     omit=omit)
        png, table = write_locality(out_dir, workspace, curves)
        summary = {
            "png": str(png), "csv": str(table), "targets": len(workspace.targets_m),
            "correction_points_m": workspace.correction_points_m.tolist(),
            "sets": [{"set": c.set, "fit_degree": c.fit_degree,
                      "fit_coefficients": [float(v) for v in c.fit_coefficients],
                      "uncorrected_mean_mm": c.uncorrected_mean_m * 1e3,
                      "error_at_0_1_m_mm": float(c.fitted(0.1)) * 1e3,
                      "error_at_0_3_m_mm": float(c.fitted(0.3)) * 1e3} for c in curves],
        }
        if as_json:
            click.echo(to_json(summary))
            return 0
        from rich.table import Table

        tab = Table(title=f"EPEC locality (paper Figure 9), {summary['targets']} targets")
        for header in ("set", "fit", "uncorrected mean mm", "fitted at 0.1 m mm",
                       "fitted at 0.3 m mm"):
            tab.add_column(header, justify="right" if header != "set" else "left")
        for s in summary["sets"]:
            tab.add_row(s["set"], "linear" if s["fit_degree"] == 1 else "quadratic",
                        f"{s['uncorrected_mean_mm']:.2f}", f"{s['error_at_0_1_m_mm']:.2f}",
                        f"{s['error_at_0_3_m_mm']:.2f}")
        console = make_console()
        console.print(tab)
        console.print(f"wrote {png} and {table}")
        return 0

    run_guarded("epec-simulate locality", run,
                json_error=(lambda message: {"error": message}) if as_json else None)


# ---------------------------------------------------------------------------------------------
# sol (synthetic downlink)
# ---------------------------------------------------------------------------------------------


@command("epec-simulate sol", EXIT_STATUSES, group=main, cmd_name="sol")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), required=True,
              help="Downlink folder to write (PDS3 products and targets.yaml).")
@click.option("--scenario", "scenario_path", type=click.Path(path_type=Path),
              help="Scenario YAML (epec-scenario/1, fixtures/scenarios/); options given "
                   "on the command line override it.")
@click.option("--seed", type=click.IntRange(min=0),
              help="Seed of the rover (errors, tilt, targets, noise); "
                   "required without --scenario.")
@click.option("--hardware-seed", "hardware_seed", type=click.IntRange(min=0),
              help="Seed of the hardware alone (arm and camera errors): the same rover over "
                   "many sols, parked with a fresh tilt each sol (default: --seed).")
@click.option("--targets", "n_targets", type=click.IntRange(min=0),
              help="Designated targets (0: a monitoring sol).  [default: 3]")
@click.option("--set", "set_name", type=click.Choice(_SET_NAMES),
              help="Table II error set of the rover's hardware.  [default: combined1]")
@click.option("--sol", type=click.IntRange(min=0), help="Sol number.  [default: 100]")
@click.option("--vehicle", type=click.Choice(MER_VEHICLES),
              help="Vehicle and flight arm.  [default: MER1]")
@click.option("--conditions", help="clean, mixed, or a Conditions preset name.  "
                                   "[default: clean]")
@click.option("--truth", "truth_path", type=click.Path(path_type=Path),
              help="Truth file (default DIR/../truth_<sol>.yaml; never inside DIR).")
@click.option("--omit", multiple=True, type=click.Choice(list(ERROR_KINDS)),
              help="Leave a kind of error out of the rover's set (repeatable).")
@click.option("--json", "as_json", is_flag=True, help="Print what was written as JSON.")
def sol_command(out_dir, scenario_path, seed, hardware_seed, n_targets, set_name, sol, vehicle,
                conditions, truth_path, omit, as_json):
    """Render one sol's downlink from a synthetic rover with perturbed arm and cameras."""

    def run():
        from epec_ground.sim.rover import SyntheticRover
        from epec_ground.sim.scenario import Scenario, load_scenario

        rover_seed = hardware_seed if seed is None else seed
        if scenario_path is None and rover_seed is None:
            raise click.UsageError("give --seed (or a --scenario that sets it)")
        base = load_scenario(scenario_path) if scenario_path is not None else Scenario()
        given = {"seed": rover_seed, "targets": n_targets, "error_set": set_name, "sol": sol,
                 "vehicle": vehicle, "conditions": conditions, "omit": tuple(omit) or None}
        sc = base.model_copy(update={k: v for k, v in given.items() if v is not None})
        rover = SyntheticRover(sc.vehicle, sc.error_set, sc.seed, sc.conditions, omit=sc.omit,
                               hardware_seed=hardware_seed)
        result = rover.render_sol(out_dir, sc.sol, targets=sc.targets, truth_path=truth_path)
        summary = {
            "sol": result.sol, "out": str(result.out_dir), "truth": str(result.truth_path),
            "vehicle": sc.vehicle, "error_set": sc.error_set, "seed": sc.seed,
            "hardware_seed": hardware_seed,
            "targets": [t.id for t in result.targets],
            "pairs": [[o.left_product_id, o.right_product_id] for o in result.observations],
        }
        if as_json:
            click.echo(to_json(summary))
        else:
            click.echo(f"{sc.vehicle} sol {sc.sol}: {len(result.observations)} stereo pairs, "
                       f"{len(result.targets)} targets -> {result.out_dir}; truth "
                       f"{result.truth_path}")
        return 0

    run_guarded("epec-simulate sol", run,
                json_error=(lambda message: {"error": message}) if as_json else None)


# ---------------------------------------------------------------------------------------------
# execute (uplinks on the true arm, verification downlink)
# ---------------------------------------------------------------------------------------------


@command("epec-simulate execute", EXIT_STATUSES, group=main, cmd_name="execute")
@click.argument("uplinks", metavar="UPLINK...", nargs=-1, required=True,
                type=click.Path(path_type=Path))
@click.option("--truth", "truth_path", type=click.Path(path_type=Path), required=True,
              help="The truth file of the sol the uplinks answer.")
@click.option("--out", "out_dir", type=click.Path(path_type=Path),
              help="Verification downlink folder to write (without it: the placements only).")
@click.option("--sol", type=click.IntRange(min=0), help="Verification sol (default: the "
                                                         "uplinks' sol + 1).")
@click.option("--verification-truth", "verification_truth", type=click.Path(path_type=Path),
              help="Truth of the verification sol (default OUT/../truth_<sol>.yaml).")
@click.option("--unapproved", is_flag=True,
              help="Execute uplinks that no one approved (tests only; an uplink goes out "
                   "only after epec-review --approve).")
@click.option("--json", "as_json", is_flag=True, help="Print the placements as JSON.")
def execute_command(uplinks, truth_path, out_dir, sol, verification_truth, unapproved, as_json):
    """Move the TRUE arm to uplinked joints, report the true final placement errors and
    render the verification downlink (paper Table IV). Each uplink must be approved
    (``epec-review --approve``) unless --unapproved, and answer the truth file (vehicle,
    sol, target)."""

    def run():
        from epec_ground.cli.batch import skip_approval_files
        from epec_ground.sim.rover import SyntheticRover

        chosen = skip_approval_files(uplinks)       # uplink/*.yaml names the exports too
        rover = SyntheticRover.from_truth(truth_path)
        if not unapproved:
            for uplink in chosen:
                _require_approval(uplink)
        result = rover.execute(chosen, truth_path, out_dir, sol=sol,
                               verification_truth_path=verification_truth)
        rows = [p.to_dict() for p in result.placements]
        if as_json:
            click.echo(to_json({
                "targets": rows,
                "verification": None if result.verification is None else {
                    "sol": result.verification.sol, "out": str(result.verification.out_dir),
                    "truth": str(result.verification.truth_path)},
            }))
            return 0
        from rich.table import Table

        table = Table(title="True placement error (synthetic rover truth)")
        for header in ("target", "uncorrected mm", "final mm", "uplink"):
            table.add_column(header, justify="left" if header in ("target", "uplink")
                             else "right")
        for r in rows:
            table.add_row(r["target_id"], f"{r['uncorrected_error_mm']:.2f}",
                          f"{r['final_error_mm']:.3f}", Path(r["uplink"]).name)
        console = make_console()
        console.print(table)
        if result.verification is not None:
            console.print(f"verification sol {result.verification.sol} -> "
                          f"{result.verification.out_dir}; truth "
                          f"{result.verification.truth_path}")
        return 0

    run_guarded("epec-simulate execute", run,
                json_error=(lambda message: {"error": message}) if as_json else None)


def _require_approval(uplink: Path) -> None:
    """Refuse (``InputError`` naming the file) an uplink without an intact approval of its
    own digest beside it: the rover executes only approved commands (SPEC §5)."""
    from epec_ground.base.errors import EpecError, InputError
    from epec_ground.uplink import approval_path_for, read_approval, read_uplink

    doc = read_uplink(uplink)
    approval_path = approval_path_for(uplink)
    if not approval_path.exists():
        raise InputError(f"not approved (no {approval_path.name}): run epec-review --approve "
                         "first, or give --unapproved", path=uplink)
    try:
        approval = read_approval(approval_path)
    except EpecError as exc:
        raise InputError(f"approval unusable ({exc.reason}): not executed", path=uplink) from exc
    if approval.uplink_digest != doc.digest:
        raise InputError(f"{approval_path.name} approves another version of the file (digest "
                         f"{approval.uplink_digest[:19]}…): not executed", path=uplink)
