"""Writes the world search's sweep files (issue 29): ``python sweeps/world_search_grid.py``
rewrites the coarse grid (world_search.toml: 1E and 4E, two handles);
``... three NAME...`` writes world_search_three.toml, the three-handle result on the named
worlds (those where the 4E half ran: compute);
``... refine NAME...`` writes world_search_refine.toml around the named worlds;
``... four NAME...`` writes world_search_4e.toml, the 4E half on the named worlds;
``... confirm NAME...`` writes world_search_confirm.toml (and _confirm_three) for them;
``--max-batch N`` sets the cells per batch; ``--file NAME`` (after the command) writes sweeps/NAME.toml instead: the coarse grid's 4E half
and the three-handle result on the worlds the first passes left out ran that way
(world_search_4e_rest, world_search_three_rest).

A world: the pair of handles h_a, h_b at rotation r +- separation s / 2 degrees around the
cup (r: the bisector of the pair's smaller arc; the paper's left / right pair is s = 180,
r = 270), the handle d from the cup's centre, the cup at (cup_x, cup_y). h_c, the third
handle of the three-handle result, sits on that bisector where its touch zone clears the
pair's, else on the bisector of the larger arc (for s = 180, r = 270 it is the paper's
centre). Worlds are named ``d6_s120_r225`` (+ ``_cx.._cy..`` off the default cup).
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ZONE = 0.05
"""Two touch zones' radii (m): 2 (hand radius + handle radius) of the packaged MJCF."""
CUP = (0.04, 0.25)
SEARCH_SEEDS = list(range(5000, 5016))
CONFIRM_SEEDS = list(range(6000, 6032))


def third(rotation: float, separation: float, distance: float) -> float:
    """The third handle: on the pair's bisector if its zone clears theirs, else opposite."""
    gap = 2 * distance * math.sin(math.radians(separation / 2) / 2)
    return rotation % 360 if gap >= ZONE else (rotation + 180) % 360


def _num(x: float) -> str:
    """A number in a world's name (TOML keys take no dots): 202.5 -> 202p5, -3 -> m3."""
    return f"{x:g}".replace(".", "p").replace("-", "m")


def world(d_cm: float, separation: float, rotation: float, cup=CUP) -> dict:
    name = f"d{_num(d_cm)}_s{_num(separation)}_r{_num(rotation)}"
    if tuple(cup) != CUP:
        name += f"_cx{_num(round(100 * cup[0], 3))}_cy{_num(round(100 * cup[1], 3))}"
    d = d_cm / 100
    return {
        "name": name,
        "handle_distance": d,
        "cup": tuple(cup),
        "angles": (
            (rotation - separation / 2) % 360,
            (rotation + separation / 2) % 360,
            third(rotation, separation, d),
        ),
    }


def parse(name: str) -> dict:
    number = r"(m?[\dp]+)"
    m = re.fullmatch(rf"d{number}_s{number}_r{number}(?:_cx{number}_cy{number})?", name)
    if not m:
        raise SystemExit(f"not a world name: {name!r}")
    values = [
        None if g is None else float(g.replace("p", ".").replace("m", "-")) for g in m.groups()
    ]
    cup = CUP if values[3] is None else (values[3] / 100, values[4] / 100)
    return world(values[0], values[1], values[2], cup)


COARSE = [world(6, s, r) for s in (60, 120, 180) for r in (135, 180, 225, 270, 315)] + [
    world(4, s, r) for s in (90, 180) for r in (225, 270, 315)
]

HEADER = """# Issue 29: is there a world in which the paper's Table 1 holds? {what}
# Written by sweeps/world_search_grid.py (its docstring defines a world and h_c's rule).
# Every world is a variant that moves the sweep's own conditions (`angles`), so the worlds
# share one compiled batch. The objective, fixed before the search ran: the fraction of
# seeds in which one seed gives the paper's whole two-handle pattern, eq. 10, rank b = 6,
# the default reading: 1E one handle >= 75 % and the other <= 25 %, 4E both >= 85 % with
# its actor experts apart (mjx_reach/analysis/world_search.py).
"""


def sweep(name: str, what: str, experiment: str, n_experts: str, worlds, seeds) -> str:
    lines = [
        HEADER.format(what=what),
        f'name = "{name}"',
        f'description = "{what}"',
        "train_seconds = 8000.0",
        "window_steps = 1000",
        f"seeds = {seeds}",
        f"experiments = {experiment}",
        f"n_experts = {n_experts}",
        'gating = ["rank"]',
        "checkpoint_every = 10",
        "eval_every = 0",
        f"max_batch = {MAX_BATCH}",
        "",
        "[conditions]",
        "h_a = { angle = 20 }",
        "h_b = { angle = 200 }",
        "h_c = { angle = 290 }",
        "",
        "[trajectories]",
        "seeds = []",
    ]
    for w in worlds:
        a, b, c = w["angles"]
        lines += ["", f"[variants.{w['name']}]", f"handle_distance = {w['handle_distance']:g}"]
        if w["cup"] != CUP:
            lines += [f"cup_x = {w['cup'][0]:g}", f"cup_y = {w['cup'][1]:g}"]
        lines.append(f"angles = {{ h_a = {a:g}, h_b = {b:g}, h_c = {c:g} }}")
    return "\n".join(lines) + "\n"


TWO, THREE = '[["h_a", "h_b"]]', '[["h_a", "h_b", "h_c"]]'


def write(name: str, text: str) -> None:
    if FILE_NAME:
        text = text.replace(f'name = "{name}"', f'name = "{FILE_NAME}"', 1)
        name = FILE_NAME
    (HERE / f"{name}.toml").write_text(text)
    print(f"sweeps/{name}.toml")


MAX_BATCH = 56
"""``--max-batch N``: cells per compiled batch (56 fills the coarse grid's batches evenly)."""
FILE_NAME: str | None = None
"""``--file NAME``: the sweep's name and file, where a pass must not overwrite one that ran."""


def main(argv: list[str]) -> None:
    global FILE_NAME, MAX_BATCH
    if "--max-batch" in argv:
        at = argv.index("--max-batch")
        MAX_BATCH = int(argv[at + 1])
        argv = argv[:at] + argv[at + 2 :]
    if "--file" in argv:
        at = argv.index("--file")
        if at + 1 >= len(argv):
            raise SystemExit("--file: give the sweep's name")
        FILE_NAME = argv[at + 1]
        argv = argv[:at] + argv[at + 2 :]
    if not argv:
        n = len(COARSE)
        write(
            "world_search",
            sweep(
                "world_search",
                f"The coarse grid, two handles: {n} worlds, 1E and 4E rank b = 6, 16 search seeds.",
                TWO,
                "[1, 4]",
                COARSE,
                SEARCH_SEEDS,
            ),
        )
        return
    kind, names = argv[0], argv[1:]
    chosen = [parse(n) for n in names]
    if kind == "three":
        write(
            "world_search_three",
            sweep(
                "world_search_three",
                f"Three handles {'on the worlds the first pass left out' if FILE_NAME else 'where the 4E half ran'}: {len(chosen)} worlds, 4E rank b = 6, "
                "16 search seeds.",
                THREE,
                "[4]",
                chosen,
                SEARCH_SEEDS,
            ),
        )
    elif kind == "four":
        write(
            "world_search_4e",
            sweep(
                "world_search_4e",
                f"The 4E half of the coarse grid {'on the worlds the first passes left out' if FILE_NAME else 'where the 1E half appeared'}: {len(chosen)} "
                "worlds, two handles, 4E rank b = 6, the search seeds.",
                TWO,
                "[4]",
                chosen,
                SEARCH_SEEDS,
            ),
        )
    elif kind == "refine":
        worlds = [w for w in refinements(chosen) if w["name"] not in {c["name"] for c in COARSE}]
        write(
            "world_search_refine",
            sweep(
                "world_search_refine",
                f"Refinement near {', '.join(names)}: {len(worlds)} worlds, two handles, "
                "1E and 4E, the search seeds.",
                TWO,
                "[1, 4]",
                worlds,
                SEARCH_SEEDS,
            ),
        )
    elif kind == "confirm":
        write(
            "world_search_confirm",
            sweep(
                "world_search_confirm",
                f"Confirmation of {', '.join(names)} on 32 fresh seeds (6000-6031), "
                "two handles, 1E and 4E.",
                TWO,
                "[1, 4]",
                chosen,
                CONFIRM_SEEDS,
            ),
        )
        write(
            "world_search_confirm_three",
            sweep(
                "world_search_confirm_three",
                f"Confirmation of {', '.join(names)} on 32 fresh seeds (6000-6031), "
                "three handles, 4E.",
                THREE,
                "[4]",
                chosen,
                CONFIRM_SEEDS,
            ),
        )
    else:
        raise SystemExit(f"unknown command {kind!r}: use refine or confirm")


def refinements(chosen) -> list[dict]:
    """Near each chosen world: the rotation +- 22.5 degrees, the separation +- 30 degrees
    (within 30-180) and the cup 3 cm nearer the shoulder (same d, s, r)."""
    out = []
    for w in chosen:
        d = round(100 * w["handle_distance"], 3)
        a, b, _ = w["angles"]
        sep = (b - a) % 360
        rot = (a + sep / 2) % 360
        for dr in (-22.5, 22.5):
            out.append(world(d, sep, (rot + dr) % 360, w["cup"]))
        for ds in (-30, 30):
            if 30 <= sep + ds <= 180:
                out.append(world(d, sep + ds, rot, w["cup"]))
        out.append(world(d, sep, rot, (w["cup"][0], w["cup"][1] - 0.03)))
    seen, unique = set(), []
    for w in out:
        if w["name"] not in seen:
            seen.add(w["name"])
            unique.append(w)
    return unique


if __name__ == "__main__":
    main(sys.argv[1:])
