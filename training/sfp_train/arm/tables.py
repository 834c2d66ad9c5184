"""The arm tables of `docs/arm.md` (and those of them the README shows), rendered from what
the runs wrote: each bundle's `train.json`, the records of `docs/results/results.json` and of
`docs/results/arm-control-period.json`, and the board table of `scripts/arm-netduinoplus2.sh`.
Each table sits between `<!-- arm:NAME -->` and `<!-- /arm:NAME -->` markers and is replaced in
place, so a rerun after new runs updates it.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from .tasks import TASKS

KINDS = {"sfp": "SFP", "chunked": "FMP", "dp": "DP", "sdp": "SDP"}
#: The seed's Table I (success %), DP / SDP / FMP / SFP, for the tasks robosuite shares with it.
SEED_TABLE_I = {
    "stack": (91.8, 90.0, 95.2, 93.0),
    "square": (32.6, 25.8, 33.0, 41.8),
    "pickplacecan": (52.3, 49.5, 74.2, 76.3),  # the seed's Pick Place (four objects)
}


def _grouped(x: float) -> str:
    return f"{x:_.0f}".replace("_", " ")


def policies(root: Path) -> str:
    rows = ["| bundle | sampler | steps × batch | parameters | demos | wall time here | obs_limit |",
            "| --- | --- | --- | ---: | ---: | ---: | ---: |"]
    for task in TASKS:
        for kind in KINDS:
            b = root / "policies" / f"{task}-{kind}"
            if not (b / "config.json").exists():
                continue
            t, c = json.loads((b / "train.json").read_text()), json.loads((b / "config.json").read_text())
            run = t["this_run"]
            rows.append(f"| `policies/{task}-{kind}` | {c['sampler']} | {t['train_config']['steps']} × "
                        f"{t['train_config']['batch']} | {_grouped(t['params'])} | {t['episodes']} | "
                        f"{run['seconds'] / 60:.0f} min ({run['steps_per_s']:.2f} steps/s, {t['threads']} thread) | "
                        f"{c.get('obs_limit')} |")
    return "\n".join(rows)


def _records(path: Path) -> list[dict]:
    return json.loads(path.read_text()) if path.exists() else []


def results(root: Path) -> str:
    rows = ["| task | policy | target | episodes | success rate (95 % CI) | evals/action | host µs/action | "
            "MCU instructions/action | MCU peak instructions/step |",
            "| --- | --- | --- | ---: | --- | ---: | ---: | ---: | ---: |"]
    order = ["expert", *KINDS]

    def key(r: dict) -> tuple:  # task, then expert and SFP, FMP, DP, SDP; f32 before int8; host before MCU
        kind = r["policy"].split()[0]
        return (list(TASKS).index(r["task"]), order.index(kind) if kind in order else len(order), r["policy"],
                r["target"] != "host")

    for r in sorted((r for r in _records(root / "docs/results/results.json") if r["task"] in TASKS), key=key):
        target = r["target"] + (f" ({r['board']})" if r.get("board") else "")
        dash = "—"
        rows.append(
            f"| {r['task']} | {r['policy']} | {target} | {r['episodes']} | {r['success_rate']:.3f} "
            f"[{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}] | "
            f"{dash if r['evals_per_action'] is None else format(r['evals_per_action'], '.3f')} | "
            f"{dash if r['host_us_per_action'] is None else format(r['host_us_per_action'], '.1f')} | "
            f"{dash if r['mcu_instructions_per_action'] is None else _grouped(r['mcu_instructions_per_action'])} | "
            f"{dash if r.get('mcu_peak_instructions_per_step') is None else _grouped(r['mcu_peak_instructions_per_step'])} |")
    return "\n".join(rows)


def control(root: Path) -> str:
    md = root / "docs/results/arm-control-period.md"
    return md.read_text().strip() if md.exists() else "(run `scripts/arm-control-period.sh`)"


def seed(root: Path) -> str:
    recs = {(r["task"], r["policy"]): r for r in _records(root / "docs/results/results.json")
            if r["target"] == "mcu" and r["task"] in TASKS}
    rows = ["| task | seed DP | seed SDP | seed FMP | seed SFP | ours DP | ours SDP | ours FMP | ours SFP |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for task in TASKS:
        ours = []
        for kind in ("dp", "sdp", "chunked", "sfp"):
            r = recs.get((task, f"{kind} int8x16"))
            ours.append("—" if r is None else f"{100 * r['success_rate']:.0f}")
        theirs = SEED_TABLE_I.get(task)
        theirs_s = ["not in Table I"] + [""] * 3 if theirs is None else [f"{x:.1f}" for x in theirs]
        label = f"{task} (seed: Pick Place, four objects)" if task == "pickplacecan" else task
        rows.append(f"| {label} | " + " | ".join(theirs_s + ours) + " |")
    return "\n".join(rows)


def netduinoplus2(root: Path) -> str:
    md = root / "docs/results/arm-netduinoplus2.md"
    if not md.exists():
        return "(run `scripts/arm-netduinoplus2.sh`)"
    return "\n".join(line for line in md.read_text().strip().splitlines() if not line.startswith("<!--"))


SECTIONS = {"policies": policies, "results": results, "control": control, "netduinoplus2": netduinoplus2,
            "seed": seed}


def render(root: Path, doc: Path, every_section: bool = True) -> None:
    """Replaces each marked section of `doc`; `every_section=False` (the README, which shows
    only some of them) skips the sections `doc` has no markers for."""
    text = doc.read_text()
    for name, make in SECTIONS.items():
        pattern = re.compile(rf"(<!-- arm:{name} -->\n)(?:.*?\n)?(<!-- /arm:{name} -->)", re.S)
        if not pattern.search(text):
            if not every_section:
                continue
            raise ValueError(f"{doc}: no <!-- arm:{name} --> section")
        body = make(root)
        text = pattern.sub(lambda m, b=body: m.group(1) + b + "\n" + m.group(2), text)
    doc.write_text(text)
