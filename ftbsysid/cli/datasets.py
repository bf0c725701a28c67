"""The ``datasets`` commands: synthetic campaigns."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ftbsysid.cli import datasets_app
from ftbsysid.cli.common import _progress, _run
from ftbsysid.cli.inputs import BadOption, check_counts


@datasets_app.command("make")
def datasets_make(
    outdir: Path = typer.Argument(..., help="Folder to write the campaign into."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random draw."),
    params: Optional[Path] = typer.Option(None, "--params", help="JSON file overriding the truth and the plan."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a campaign already in OUTDIR."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress output."),
    effects: Optional[str] = typer.Option(None, "--effects", help="Unmodelled effects in the truth: NAME[=VALUE],... An effect of the registry (ftbsysid.model.effects.EFFECTS, e.g. blowing_dead_time, coulomb_friction_roll) at its typical value, VALUE replacing its magnitude; or an Effects field, e.g. T_d=0.01."),
    family: Optional[str] = typer.Option(None, "--family", help="Family of static truths: default (polynomials with one kink) or stress (saturating, asymmetric, coupled shapes and attitude-dependent blowing, drawn from the seed)."),
    plan_preset: Optional[str] = typer.Option(None, "--plan-preset", help="Run plan to start from: default, tunnel-day (sweeps on the axes, a sparse unblown off-axis grid, six free runs to the gamma stop, one blowing), tunnel-day-dense (the same with off-axis holds every 5 deg) or free-only."),
    visibility: Optional[float] = typer.Option(None, "--visibility", help="Size the one effect of --effects so that its signature is this many times the noise (rms, in the channel where it acts most)."),
    plan_add: Optional[Path] = typer.Option(None, "--plan-add", help="An experiment-design document (ftbsysid design --json plan.json): its holds, free releases and step runs are flown after the campaign's own runs, which stay as without it."),
) -> None:
    """Write a synthetic campaign (wind_off, static, step and free runs) and its truth."""

    def go() -> None:
        from ftbsysid.datasets import CampaignSpec, make_campaign
        from ftbsysid.datasets.visibility import with_effects

        check_counts(("--seed", seed, 0))
        if overwrite and (any(outdir.glob("*.h5")) or any(outdir.glob("*.hdf5"))) \
                and not (outdir / "truth.json").exists():
            # --overwrite replaces a synthetic campaign, never a folder of the rig's run logs
            raise BadOption(f"{outdir}: holds run files but no truth.json: not a synthetic campaign; "
                            "not overwritten")
        spec = (CampaignSpec.from_file(params) if params else CampaignSpec()).chosen(family=family, plan_preset=plan_preset)
        if plan_add is not None:
            from ftbsysid.datasets.plan_add import with_plan_add

            spec = with_plan_add(spec, plan_add)
        spec, extra = with_effects(spec, seed, effects, visibility)
        with _progress(quiet, "simulating runs") as tick:
            info = make_campaign(outdir, seed=seed, spec=spec, overwrite=overwrite, progress=tick, truth_extra=extra)
        v = extra.get("visibility")
        typer.echo((f"{v['effect']}: {v['magnitude']} (visibility {v['visibility']:.3g} in {v['channel']})\n" if v else "")
                   + f"wrote {len(info.files)} runs to {info.folder} (truth: {info.truth_path.name})")

    _run(go)

