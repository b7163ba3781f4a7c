"""Report sections of issues 19, 20 and 22: the geometries and the generalisation test,
the saved agents (contact sheets, the policy field), and the code a mixed directory ran.

Each section takes the report (``report._Report``) and adds to it only when the results
hold what it needs. The saved-agents section re-runs agents, so it imports JAX, lazily:
the rest of the analysis stays JAX-free.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from mjx_reach.analysis import worlds
from mjx_reach.analysis.format import markdown_table
from mjx_reach.core.atomic import atomic_write_bytes

CONTACT_FRAMES = 6


def code_mix(report) -> None:
    """Where a directory was resumed under other code (``--allow-mixed-code``): which
    cells ran with which code."""
    manifest = report.results.manifest
    if not manifest.get("mixed_code"):
        return
    cells = report.results.cells
    columns = [
        c for c in ("code_commit", "code_dirty", "code_digest", "checkpoint_code") if c in cells
    ]
    mix = cells.groupby(columns, dropna=False).size().rename("cells").reset_index()
    report.add(
        "## Mixed code",
        "",
        "**This directory was resumed under other code** (`--allow-mixed-code`): results of "
        "different code are different results. The invocations:",
        "",
    )
    for entry in manifest.get("code_history", []):
        code = entry.get("code") or {}
        state = "dirty" if code.get("dirty") else "clean"
        report.add(
            f"- {entry.get('started_at')}: commit {str(code.get('commit'))[:12]}, {state}, "
            f"source {str(code.get('source_digest'))[:10]}"
        )
    report.add("", "Cells by the code they ran with (a checkpoint's other code named):", "")
    report.table(mix)


def geometries(report) -> None:
    """Findings per geometry (when the sweep varies it) and the generalisation test."""
    results = report.results
    cells = results.done
    varied = [c for c in worlds.GEOMETRY if c in cells and cells[c].nunique() > 1]
    if varied:
        table = worlds.robustness_table(results)
        if not table.empty:
            report.add(
                "## Findings across geometries",
                "",
                "Each finding judged seed by seed; a cell gives k/n seeds where it holds and "
                "the 95% Wilson interval of the fraction (%).",
                "",
            )
            report.table(worlds.robustness_matrix(table).reset_index(), None)
            report.add("(Every fraction and interval: `robustness.csv`.)", "")
            atomic_write_bytes(report.out / "robustness.csv", table.to_csv(index=False).encode())
            report.add("### Which findings depend on the geometry", "")
            report.table(worlds.verdicts(table), "robustness_verdicts.csv")
            report.figure(
                "separation_curve",
                "Separation against handle distance",
                worlds.separation_curve(table),
            )
    gen = worlds.generalisation_table(results)
    if gen.empty:
        return
    report.add(
        "## Generalisation: handles never trained",
        "",
        f"The noise-free grid test with the handle every few degrees around the cup; 'away' "
        f"is the mean over the reachable handles at least {worlds.AWAY:g} degrees from every "
        "trained one, per seed, then IQM [95% CI] over seeds.",
        "",
    )
    away = worlds.away_from_training(results)
    report.table(worlds.away_matrix(away).reset_index())
    atomic_write_bytes(report.out / "generalisation_away.csv", away.to_csv(index=False).encode())
    atomic_write_bytes(report.out / "generalisation.csv", gen.to_csv(index=False).encode())
    default = {"cup_x": 0.04, "cup_y": 0.25, "handle_distance": 0.04}
    frame = worlds.generalisation_frame(results)
    chosen = (
        default
        if all(np.isclose(frame[k], v).any() for k, v in default.items() if k in frame)
        else None
    )
    fig = worlds.generalisation_figure(results, chosen)
    if fig is not None:
        report.figure("generalisation_polar", "Success around the cup (default geometry)", fig)


def saved_agents(report) -> None:
    """Saved agents: the size per replicate, a contact sheet per experiment and a 4-expert
    replicate's policy field."""
    directory = Path(report.results.directory)
    files = sorted((directory / "agents").glob("*.npz"))
    if not files:
        return
    import mjx_reach
    from mjx_reach.trained import render
    from mjx_reach.trained.watch import policy_field, rollout_clip

    cells = report.results.done.set_index("cell_id")
    sizes = pd.DataFrame(
        {"cell_id": [p.stem for p in files], "bytes": [p.stat().st_size for p in files]}
    )
    sizes = sizes[sizes["cell_id"].isin(cells.index)]
    sizes["n_experts"] = cells.loc[sizes["cell_id"], "n_experts"].to_numpy()
    size_table = sizes.groupby("n_experts")["bytes"].agg(["count", "mean"]).reset_index()
    size_table["kB per replicate"] = (size_table.pop("mean") / 1000).round(1)
    report.add(
        "## Saved agents",
        "",
        "Every finished replicate's agent is in `agents/` (`mjx_reach.load_agents`, "
        "`mjx-reach test`, `mjx-reach watch`).",
        "",
        markdown_table(size_table.rename(columns={"count": "replicates"})),
        "",
    )
    messages: list[str] = []
    for experiment, group in report.results.done.groupby("experiment", sort=False):
        pick = group.sort_values(["n_experts", "seed"], ascending=[False, True]).iloc[0]
        (agent,) = mjx_reach.load_agents(directory, cell_id=pick["cell_id"])
        rows = {}
        for condition in agent.cell.conditions:
            clip = rollout_clip(agent, condition, starts=1)
            frames, _ = render.arm_frames(clip, 240, 240, on_fallback=messages.append)
            index = np.linspace(0, len(frames) - 1, CONTACT_FRAMES).round().astype(int)
            rows[f"{condition}: {clip.outcome[0]}"] = frames[index]
        title = f"{experiment}: {pick['model']}, seed {pick['seed']} (cell {pick['cell_id']})"
        report.figure(
            f"contact_{experiment}", f"Reaching, {experiment}", render.contact_sheet(rows, title)
        )
    if messages:
        report.add(f"({messages[0]})", "")
    four = report.results.done[report.results.done["n_experts"] > 1]
    if four.empty:
        return
    pick = four.sort_values(["n_conditions", "seed"], ascending=[False, True]).iloc[0]
    (agent,) = mjx_reach.load_agents(directory, cell_id=pick["cell_id"])
    postures, eps, top, names = policy_field(agent)
    fig = render.policy_field_figure(
        postures,
        eps,
        top,
        names,
        int(pick["n_experts"]),
        title=f"{pick['experiment']}: {pick['model']}, seed {pick['seed']}: toward the actor's "
        "equilibrium point (0.3 of the way), coloured by the top actor expert",
    )
    report.add(
        "The actor gate sees only the eye's gaze on the handle, so within a condition one "
        "expert is on top everywhere: the colours show which expert serves which handle.",
        "",
    )
    report.figure("policy_field", "The actor's policy field", fig)


def accommodation(report) -> None:
    """Issue 21: new skills from old. Where the results hold moved cells (the sequence
    ``[right, new handle]``): the recruitment classes against delta, transfer against the
    fresh models of the stage-1 directory, forgetting, and the framing's verdicts."""
    from mjx_reach.analysis import accommodation as acc

    results = report.results
    try:
        study = acc.study_of(results)
    except acc.ResultsError as err:
        report.add(f"(The stage-1 directory could not be read: {err}.)", "")
        study = acc.Study(results, results if acc._has_fresh(results) else None)
    first = study.first
    first_dir = acc.find_first_stage(results) if first is not results else None
    rows = acc.seed_rows(study)
    if rows.empty:
        return
    fresh = acc.fresh_rows(first)
    report.add(
        "## New skills from old: assimilation, latent duplication, accommodation",
        "",
        f"Each model learned the `{acc.OLD}` handle, then the handle moved by delta degrees "
        "around the cup (0: it stayed) and training went on. The actor expert on top of the "
        "moved handle at the end is classed against the old handle's ranking at the switch: "
        "the old top (assimilation), the old runner-up (latent duplication used), or an "
        "expert ranked third or lower (accommodation); with a new top drawn at random "
        "among E experts the fractions would be 1/E, 1/E and the rest (25 / 25 / 50 % with "
        "4). k/n seeds (% [95% Wilson CI]).",
        "",
        "Fresh baselines: " + (f"`{first_dir}`" if first_dir is not None else "this directory")
        if first is not None
        else "No stage-1 directory found: no transfer against fresh models.",
        "",
    )
    moved = acc.moved_cells(results)
    if len(moved) > rows["cell_id"].nunique():
        report.add(
            f"{len(moved) - rows['cell_id'].nunique()} of {len(moved)} moved cells have no test "
            "at the switch (in this directory or its stage 1) and are left out.",
            "",
        )
    agree, compared = acc.switch_agreement(study)
    if compared:
        report.add(
            f"Each continued run's first test (at the switch) equals the final test of the "
            f"stage-1 run it started from, to the last digit, in {agree} of {compared} cells.",
            "",
        )
    report.table(acc.recruitment_table(rows), "accommodation_recruitment.csv")
    atomic_write_bytes(
        report.out / "accommodation_fractions.csv",
        acc.fractions(rows).to_csv(index=False).encode(),
    )
    atomic_write_bytes(report.out / "accommodation_seeds.csv", rows.to_csv(index=False).encode())
    fig = acc.recruitment_figure(rows)
    if fig is not None:
        report.figure("accommodation_recruitment", "Recruitment against delta", fig)
    by_class = acc.by_class_table(rows)
    if not by_class.empty:
        report.add(
            "### What goes with each class (every move, delta > 0)",
            "",
            "Per class: how often the new top was already the moved handle's top before "
            "any training on it (prior top), the moved handle's success then, the old "
            "skill kept without its top actor expert at the switch (the runner-up's "
            "latent duplication), and the transfer. IQM [95% CI] over the class's seeds.",
            "",
        )
        report.table(by_class, "accommodation_by_class.csv")
    report.add(
        "### Transfer, forgetting and the new skill's knock-out",
        "",
        "IQM [95% CI] over seeds. FT = (AUC - AUC_fresh) / (1 - AUC_fresh) over the second "
        "phase (Continual World); time to 85 %: runs that never reach it count as the "
        "phase's length; P(faster than fresh): probability that a moved seed reaches 85 % "
        "before a fresh one. Forgetting: the old handle's success at the switch minus at "
        "the end, in points. Kept: success on the new handle without its top actor expert "
        "/ intact success.",
        "",
    )
    report.table(acc.transfer_table(rows, fresh), "accommodation_transfer.csv")
    fig = acc.transfer_figure(rows)
    if fig is not None:
        report.figure("accommodation_transfer", "Transfer and forgetting against delta", fig)
    controls = acc.find_controls(results)
    control = None
    if controls:
        control = pd.concat([acc.load_control_rows(c) for c in controls], ignore_index=True)
    against = acc.class_against_control(rows, control)
    if not against.empty:
        named = ", ".join(f"`{c}`" for c in controls) or "none beside this directory"
        report.add(
            "### The classes against the delta-0 control",
            "",
            "Per model: the classes at each delta against delta 0 trained with the moves' "
            "ability (the control: the handle did not move, the exploration restarted as "
            "at every move). Fisher's exact p per class (that class or not, this row or the "
            "control), the permutation p of the whole class distribution against the "
            "control's, and the permutation p of the class against delta over every delta "
            "of the model (9999 permutations, seed 0). A second control, delta 0 with the "
            f"ability not restarted (`ability = run`; directories: {named}), is a row of "
            "the table, tested against the same control: it tells the exploration's "
            "restart from drift. A p above 0.05 is no evidence of no effect.",
            "",
        )
        report.table(against, "accommodation_against_control.csv")
        prior = acc.class_against_control(rows, control, column="prior_class")
        if not prior.empty:
            report.add(
                "The same, with the new top read against the moved handle's own ranking "
                "at the switch (prior top, prior runner-up, other):",
                "",
            )
            report.table(prior, "accommodation_prior_against_control.csv")
    verdicts = acc.verdicts(rows)
    if not verdicts.empty:
        report.add("### The framing's claims, per model", "")
        report.table(verdicts, "accommodation_verdicts.csv")


def gating_zoo(report) -> None:
    """Issue 28: which gate keeps skills apart (:mod:`mjx_reach.analysis.gating_zoo`), where
    the sweep's multi-expert cells hold at least three gating kinds."""
    from mjx_reach.analysis import gating_zoo as zoo

    results = report.results
    if not zoo.is_zoo(results):
        return
    seeds = zoo.seed_rows(results)
    if seeds.empty:
        return
    report.add(
        "## Which gate keeps skills apart",
        "",
        "Every gating kind under the paper's eq. 10 (docs/model.md section 3a), seed by seed. "
        "*Apart*: the handles' top actor experts differ at the last test; *apart at step 0*: "
        "they differ under the initial gate weights, which a gate that never learns keeps; "
        "*kept*: success with the handle's top actor expert knocked out over the intact "
        "success, the mean over the handles. Counts are k/n seeds with 95% Wilson intervals; "
        "success and kept are IQM [95% CI] over seeds.",
        "",
    )
    atomic_write_bytes(report.out / "gating_zoo_seeds.csv", seeds.to_csv(index=False).encode())
    report.table(zoo.headline_table(seeds), "gating_zoo_headline.csv")
    against = zoo.against_reference(seeds)
    if not against.empty:
        report.add(
            f"### Against {zoo.REFERENCE}",
            "",
            "P(improvement) over seeds (Mann-Whitney; 95% percentile bootstrap CI resampling "
            "both groups); Fisher's exact test of the apart counts.",
            "",
        )
        report.table(against, "gating_zoo_against_rank.csv")
    sequential = zoo.sequential_rows(results)
    if not sequential.empty:
        atomic_write_bytes(
            report.out / "gating_zoo_sequential_seeds.csv",
            sequential.to_csv(index=False).encode(),
        )
        report.add(
            "### Sequential training",
            "",
            "The first skill's forgetting (success at the switch minus at the end, points) and "
            "the second skill's forward transfer against the same model trained on it alone "
            "(Continual World), IQM [95% CI] over seeds.",
            "",
        )
        report.table(zoo.sequential_table(sequential), "gating_zoo_sequential.csv")
    report.add("### Verdict", "")
    for experiment in dict.fromkeys(seeds["experiment"]):
        for line in zoo.verdict(seeds, experiment):
            report.add(f"- {line}")
    report.add("")
    report.figure(
        "gating_zoo_separation", "Actor experts apart, by gate", zoo.separation_figure(seeds)
    )
    report.figure(
        "gating_zoo_profiles",
        "Performance profiles of the worst handle",
        zoo.profile_figure(seeds),
    )
