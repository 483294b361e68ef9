"""docs/results.md from the benchmarks' JSON.

    python -m bench.report            # writes docs/results.md
    python -m bench.report --check    # exits 1 with a diff when docs/results.md is not what it would write

Every figure in docs/results.md is read from bench/results/*.json (what the Makefile's `bench` target
writes, and the five-seed training study) or bench/results/experiments/*.json (variants, per-seed sweeps,
comparisons against a base revision, repeats, runs of earlier code). Each section names its files with the
command, machine and date in the file's "meta" block. Rendering is a pure function of those files: fixed
number formats, no clock, no git, no dictionary order that the JSON does not fix. A file that is missing,
or lacks a key a section reads, stops the report with an error naming the file and the key.
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import re
import statistics
import sys
from functools import partial
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
OUT = ROOT / "docs" / "results.md"
COMMAND = ".venv/bin/python -m bench.report"

# Targets the JSON files do not carry: the project's requirements as the README stated them (the other
# targets are read from the files' own "targets").
GROUPING_GOAL_ERROR_TARGET_M = 0.01   # the decoder's goal error, median over seeds, under 1 cm
OBSTACLE_GOAL_TOLERANCE_M = 1e-4      # the planner's goal tolerance, 0.1 mm


class ReportError(Exception):
    """A results file the report needs is missing or unreadable, or lacks a key the report reads."""


class Node:
    """A JSON object or array read from one results file. Item access fails with a ReportError naming the
    file and the key path; objects and arrays inside come back as Nodes, numbers and strings as they are."""

    __slots__ = ("value", "file", "path")

    def __init__(self, value, file: str, path: str = ""):
        self.value, self.file, self.path = value, file, path

    def __getitem__(self, key):
        try:
            child = self.value[key]
        except (KeyError, IndexError, TypeError):
            raise ReportError(f"{self.file}: no {self.path}[{json.dumps(key)}] (a key bench.report reads); "
                              "re-run the benchmark that writes the file, or fix the report") from None
        return wrap(child, self.file, f"{self.path}[{json.dumps(key)}]")

    def get(self, key, default=None):
        return self[key] if key in self.value else default

    def __contains__(self, key) -> bool:
        return key in self.value

    def __len__(self) -> int:
        return len(self.value)

    def __iter__(self):
        if isinstance(self.value, dict):
            return iter(self.value)
        return (self[i] for i in range(len(self.value)))

    def keys(self):
        return list(self.value)

    def items(self):
        return [(k, self[k]) for k in self.value]

    def values(self):
        return [self[k] for k in self.value]


def wrap(value, file: str, path: str = ""):
    return Node(value, file, path) if isinstance(value, (dict, list)) else value


class Results:
    """The results folder; each file is read on first use, by its name relative to the folder."""

    def __init__(self, folder: Path):
        self.folder, self.loaded = Path(folder), {}

    def __getitem__(self, name: str) -> Node:
        if name not in self.loaded:
            path = self.folder / name
            if not path.is_file():
                raise ReportError(f"{path}: missing (bench.report reads it; re-run the benchmark that writes it)")
            try:
                value = json.loads(path.read_text())
            except ValueError as e:
                raise ReportError(f"{path}: not valid JSON ({e})") from None
            self.loaded[name] = Node(value, f"bench/results/{name}")
        return self.loaded[name]


# ---------------------------------------------------------------------------------------------- formats

def fixed(x: float, digits: int = 2) -> str:
    return f"{x:.{digits}f}"


def sig(x: float, n: int = 3) -> str:
    """n significant digits, never an exponent (a number of 10^n or more keeps its integer digits)."""
    if x == 0:
        return "0"
    return f"{x:.{max(n - 1 - math.floor(math.log10(abs(x))), 0)}f}"


def sci(x: float, digits: int = 1) -> str:
    """1.2e-5 (no exponent padding)."""
    mantissa, exponent = f"{x:.{digits}e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def times(x: float, digits: int = 2) -> str:
    return f"{x:.{digits}f}x"


def span(values, fmt=sig) -> str:
    lo, hi = min(values), max(values)
    return fmt(lo) if fmt(lo) == fmt(hi) else f"{fmt(lo)}-{fmt(hi)}"


def verdict(ok: bool) -> str:
    return "**met**" if ok else "**missed**"


def of(count: int, total: int) -> str:
    return f"{count} of {total}"


def meets(value: float, spec: str) -> bool:
    """`value` against a target written as "<= 1.5", "< 60.0", ">= 200.0" or "> 1"."""
    m = re.fullmatch(r"\s*(<=|>=|<|>)\s*([-+0-9.eE]+)\s*", spec)
    if not m:
        raise ReportError(f"a target bench.report cannot read: {spec!r}")
    op, bound = m.group(1), float(m.group(2))
    return {"<=": value <= bound, ">=": value >= bound, "<": value < bound, ">": value > bound}[op]


def table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def anchor(title: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")


def sources(docs: list[Node]) -> str:
    """Where each file of a section came from: its command, machine and date (its "meta")."""
    lines = ["Sources:"]
    for doc in docs:
        meta = doc["meta"]
        note = f"; meta {meta['recorded']}" if "recorded" in meta else ""
        rev = f", code at {meta['git_revision']}" if "git_revision" in meta else ""
        lines.append(f"- `{doc.file}`: {meta['machine']}, {meta['date']}{rev}{note}.  \n"
                     f"  `{meta['command']}`")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ training results

GROUPING_ROWS = (  # (label, file): the rows of the five-seed table
    ("the paper's objective (`atp-train` default)", "grouping_paper.json"),
    ("`--goal-fk`", "grouping_goal_fk.json"),
    ("`--motion-types 2`", "grouping_motion_types.json"),
    ("`--motion-types 2 --restarts 2`, float32 kinematics (the bundled model's code)",
     "experiments/grouping_motion_types_restarts2_before_issue8.json"),
    ("`--motion-types 2 --restarts 2`, float64 URDF kinematics", "grouping_motion_types_restarts2.json"),
    ("`--goal-perturbation hand_path --motion-types 2 --restarts 2`", "grouping_hand_path_motion_types_restarts2.json"),
    ("`--goal-perturbation hand_path --motion-types 2 --restarts 2`",
     "experiments/grouping_hand_path_motion_types_restarts2_seeds5-9.json"),
)
TEN_SEED_ROWS = (  # (label, seeds 0-4, seeds 5-9)
    ("`--motion-types 2 --restarts 2`, float32 kinematics", "experiments/grouping_motion_types_restarts2_before_issue8.json",
     "experiments/grouping_motion_types_restarts2_seeds5-9_before_issue8.json"),
    ("`--motion-types 2 --restarts 2`, float64 URDF kinematics", "grouping_motion_types_restarts2.json",
     "experiments/grouping_motion_types_restarts2_seeds5-9.json"),
    ("`--goal-perturbation hand_path --motion-types 2 --restarts 2`", "grouping_hand_path_motion_types_restarts2.json",
     "experiments/grouping_hand_path_motion_types_restarts2_seeds5-9.json"),
)


def seeds_text(runs: Node) -> str:
    seeds = [r["seed"] for r in runs]
    return f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else ", ".join(map(str, seeds))


def grouping_counts(runs: Node) -> tuple[int, int, int]:
    """(bottles share a code, bags share a code, the paper's grouping) over the runs."""
    bottles = sum(r["demo_codes"][0] == r["demo_codes"][1] for r in runs)
    bags = sum(r["demo_codes"][2] == r["demo_codes"][3] for r in runs)
    return bottles, bags, sum(bool(r["paired_grouping"]) for r in runs)


def grouping(*docs: Node) -> str:
    rows, grouped_all, precise = [], [], []
    for (label, _), doc in zip(GROUPING_ROWS, docs):
        runs = doc["runs"]
        n = len(runs)
        bottles, bags, paired = grouping_counts(runs)
        median = statistics.median(r["raw_goal_error_median_m"] for r in runs)
        worst = [100 * r["raw_goal_error_max_m"] for r in runs]
        restarts = doc.get("restarts", 1)
        seconds = span([r["seconds"] for r in runs], partial(fixed, digits=0))
        trained = f"{seconds} s" + (f" (the kept run of {restarts})" if restarts > 1 else "")
        name = f"{label}, seeds {seeds_text(runs)}"
        if paired == n:
            grouped_all.append(name)
        if median < GROUPING_GOAL_ERROR_TARGET_M:
            precise.append(name)
        rows.append([label, seeds_text(runs), of(bottles, n), of(bags, n), f"**{of(paired, n)}**",
                     ", ".join(str(r["informative_channels"]) for r in runs),
                     f"**{fixed(100 * median, 1)} cm** ({span(worst, partial(fixed, digits=1))} cm)", trained])
    head = ["training", "seeds", "bottles share a code", "bags share a code", "paper's grouping (both, distinct)",
            "informative z channels per seed", "decoder goal error over the workspace box: median over seeds "
            "(largest per seed)", "training time per seed"]
    return "\n\n".join([
        "Each recipe is trained on the paper's four demonstrations (two bottle grasps, two bag grasps) once per "
        "seed, and the model is read without labels: which discrete code each demonstration encodes to, how "
        "many continuous channels carry information, and the decoder's raw goal error (before projection) over "
        "the paper's workspace box, z = 0, the codes the demonstrations use.",
        table(head, rows),
        f"Target: the paper's grouping in every seed — {verdict(bool(grouped_all))} by "
        f"{'; '.join(grouped_all) or 'none'}. Decoder goal error median under "
        f"{fixed(100 * GROUPING_GOAL_ERROR_TARGET_M, 0)} cm — {verdict(bool(precise))} by {'; '.join(precise) or 'none'}."])


def grouping_ten_seeds(*docs: Node) -> str:
    rows = []
    for i, (label, _, _) in enumerate(TEN_SEED_ROWS):
        first, second = docs[2 * i]["runs"], docs[2 * i + 1]["runs"]
        missed = [str(r["seed"]) for r in (*first, *second) if not r["paired_grouping"]]
        a, b = grouping_counts(first)[2], grouping_counts(second)[2]
        rows.append([label, of(a, len(first)), of(b, len(second)), f"**{of(a + b, len(first) + len(second))}**",
                     ", ".join(missed) or "none"])
    return "\n\n".join([
        "The same study over ten seeds, to tell a change of method from seed noise: one set of five seeds moves "
        "with bit-level changes of the inputs (float32 against float64 kinematics).",
        table(["training", "paper's grouping, seeds 0-4", "seeds 5-9", "ten seeds", "seeds that miss"], rows)])


def kinds_found(auto: Node) -> str:
    runs, kinds = auto["runs"], auto["kinds_found"]
    n = len(runs)
    paired = sum(bool(r["paired_grouping"]) for r in runs)
    own = [r["raw_goal_error_own_region_median_m"] for r in runs]
    scores = ", ".join(f"{k} kinds {fixed(v, 3)}" for k, v in kinds["silhouette_by_count"].items())
    dist = kinds["distances_m"]
    rows = [[f"demonstration {i}", *[fixed(100 * v, 1) for v in row], str(kinds["kind_of_demo"][i])]
            for i, row in enumerate(dist)]
    missed = [str(r["seed"]) for r in runs if not r["paired_grouping"]]
    return "\n\n".join([
        "`--motion-types auto`: the number of kinds and which demonstration is of which are found from the "
        "demonstrations alone (`atp/learn/kinds.py`): the distance between two demonstrations' hand paths and "
        "approach axes after moving one onto the other's goal, single-linkage clustering, the count whose "
        "clusters have the largest mean silhouette; the codes are then taught those kinds (the kind term). On "
        "the paper's four demonstrations (cm):",
        table(["", *[f"{i}" for i in range(len(dist))], "kind"], rows),
        f"Mean silhouette: {scores}: **{kinds['count']} kinds**, ({', '.join(str(k) for k in kinds['kind_of_demo'])}). Trained with "
        f"`--motion-types auto --goal-fk`, seeds {seeds_text(runs)}: the paper's grouping in **{of(paired, n)}** "
        f"(target at least 9 of 10 — {verdict(paired >= 9 and kinds['count'] == 2)}; missed: "
        f"{', '.join(missed) or 'none'}); the decoder's raw goal error over each model's own goal region, z = 0: "
        f"median over seeds **{fixed(100 * statistics.median(own), 2)} cm** ({span([100 * v for v in own], partial(fixed, digits=2))} cm; "
        f"target under 1 cm — {verdict(statistics.median(own) < 0.01)}); training "
        f"{span([r['seconds'] for r in runs], partial(fixed, digits=0))} s per seed."])


FAMILY_METHODS = (("atp", "ATP (unlabelled, the nearest demonstration's c and z)"),
                  ("warp_nearest", "the nearest demonstration of the kind warped onto the goal"),
                  ("dmp", "a DMP of it"), ("promp", "a ProMP per kind, given the labels"),
                  ("blend_rule", "the blend rule with no model (the kind's nearest by inverse squared goal distance, projected)"))


def family(f: Node) -> str:
    runs = f["runs"]
    n = len(runs)
    exact = sum(bool(r["grouping"]["exact"]) for r in runs)
    counts = [r["atp_train_output"]["kinds_found"]["count"] for r in runs]
    rows = []
    for key, label in FAMILY_METHODS:
        if key == "atp":
            med = [r["atp"]["joint_rms_rad"]["median"] for r in runs]
            p90 = [r["atp"]["joint_rms_rad"]["p90"] for r in runs]
            per_kind = {k: statistics.median([r["atp"]["joint_rms_rad_median_per_kind"][k] for r in runs])
                        for k in f["kinds"]}
            rows.append([label, f"**{fixed(statistics.median(med), 4)}** ({span(med, partial(fixed, digits=4))})",
                         fixed(statistics.median(p90), 4), *[fixed(per_kind[k], 4) for k in f["kinds"]]])
            continue
        b = f["baselines"][key]
        rows.append([label, fixed(b["joint_rms_rad"]["median"], 4), fixed(b["joint_rms_rad"]["p90"], 4),
                     *[fixed(b["joint_rms_rad_median_per_kind"][k], 4) for k in f["kinds"]]])
    ratio_rows = []
    for key, target in f["targets"].items():
        values = [r["ratios"][key]["ratio"] for r in runs]
        med = statistics.median(values)
        met = sum(bool(r["ratios"][key]["met"]) for r in runs)
        ratio_rows.append([f"ATP / {key.split('/', 1)[1]}", f"**{fixed(med, 3)}**", span(values, partial(fixed, digits=3)),
                           target, f"{of(met, n)} seeds; median {verdict(meets(med, target))}"])
    raw = [r["grouping"]["raw_goal_error_median_m"] for r in runs]
    goals = len(f["demonstrations"]["goals_m"][f["kinds"][0]])
    between = [r["atp_z_between"]["joint_rms_rad"]["median"] for r in runs]
    between_ratios = ", ".join(
        f"{key.split('/', 1)[1]} {fixed(statistics.median([r['atp_z_between']['ratios'][key]['ratio'] for r in runs]), 3)}"
        for key in runs[0]["atp_z_between"]["ratios"].keys() if key != "over")
    blend = statistics.median([r["ratios"]["atp/blend_rule"]["ratio"] for r in runs])
    return "\n\n".join([
        f"Our own family (`bench/family.py`): {len(f['kinds'])} kinds ({', '.join(f['kinds'])}) each taught at {goals} "
        "goals, whose detours depend non-linearly on the goal (sin^2 of its place in the box), "
        f"{f['demonstrations']['count']} unlabelled demonstrations; ATP trained with `atp-train {f['train_args']}`, "
        f"seeds {seeds_text(runs)}; {f['pairs']} (kind, held-out goal) pairs inside the demonstrated goals, each method "
        "given the kind's demonstration nearest the goal and compared with the teacher there (joint RMS, rad).",
        f"Kinds found: {', '.join(str(c) for c in sorted(set(counts)))} (of {len(f['kinds'])}); the demonstrations' "
        f"codes partition them exactly by kind in **{of(exact, n)}** seeds (target at least 9 of 10 with the number of "
        f"kinds right — {verdict(exact >= 9 and all(c == len(f['kinds']) for c in counts))}). The decoder's raw goal "
        f"error over the held-out plans: median {fixed(100 * statistics.median(raw), 2)} cm.",
        table(["method", "joint RMS, median (over seeds for ATP)", "p90", *[f"median, {k}" for k in f["kinds"]]], rows),
        table(["ratio of medians", "median over seeds", "range", "target", "met"], ratio_rows),
        f"ATP over the blend rule that made its data: {fixed(blend, 3)}. Beside the targets' protocol, with no target: "
        "the same c with z interpolated between the codes of the demonstrations on it by the inverse squared "
        f"distance of their goals: joint RMS median {fixed(statistics.median(between), 4)} rad "
        f"({span(between, partial(fixed, digits=4))}); ratios of medians over seeds: {between_ratios}."])


def training(base: Node, goal_fk: Node) -> str:
    rows, notes = [], []
    for label, doc in (("the paper's objective", base), ("`--goal-fk` (goal term on reconstructions and prior decodes)",
                                                       goal_fk)):
        target = doc["targets"]
        ok_ratio, ok_s = meets(doc["ratio"], target["ratio"]), meets(doc["atp_train_seconds"], target["seconds"])
        rows.append([label, f"**{fixed(doc['atp_train_seconds'], 1)} s**", f"{fixed(doc['bare_mlp_seconds'], 1)} s",
                     f"**{fixed(doc['ratio'], 2)}**", f"{target['ratio']}: {verdict(ok_ratio)}",
                     f"{target['seconds']} s: {verdict(ok_s)}"])
        notes.append(f"{label}: ratio {verdict(ok_ratio)}, time {verdict(ok_s)}")
    return "\n\n".join([
        f"`atp-train`'s loop on the paper configuration ({base['samples']} augmented samples, {base['epochs']} epochs, "
        f"batch {base['batch']}, {base['threads']} thread) against a bare loop training plain MLPs of the same sizes on "
        "the same data in the same run. Targets: the ratio and the absolute time below.",
        table(["objective", "atp-train", "bare MLP loop", "ratio", "target ratio", "target time"], rows),
        "Targets — " + "; ".join(notes) + "."])


GENERALIZATION_REFERENCES = (
    ("dmp", "DMP (joint space, goal by IK)"),
    ("promp", "ProMP (two demonstrations, conditioned on the IK goal)"),
    ("projected_demo", "the demonstration projected onto the goal"),
    ("dmp+orientation", "reference: DMP, goal by IK holding the demonstration's hand orientation"),
    ("projected_demo+orientation", "reference: the projected demonstration holding the hand orientation"),
    ("hand_path_warp", "reference: the hand-path rule applied to the demonstration (no model)"),
)


def generalization_labels(g: Node) -> tuple[tuple[str, str], ...]:
    """The rows: each ATP variant the run trained (by its atp-train flags), then the baselines."""
    atp = []
    for name, flags in g["variants"].items():
        if name == "bundled":
            atp.append(("atp:bundled", f"ATP, bundled `{g['bundled_model']}`"))
        elif not len(flags):
            atp.append((f"atp:{name}", "ATP, `atp-train` (the paper's objective)"))
        else:
            atp.append((f"atp:{name}", f"ATP, `{' '.join(flags)}`"))
    return (*atp, *GENERALIZATION_REFERENCES)


BASELINES = ("dmp", "promp", "projected_demo")


def generalization(g: Node, *other_seeds: Node) -> str:
    summary, rows, failures = g["summary"], [], []
    common = None
    for key, label in generalization_labels(g):
        s = summary[key]
        common = s["joint_rms_rad_common_pairs"]["pairs"]
        rows.append([label, f"{fixed(s['joint_rms_rad']['median'], 3)} / {fixed(s['joint_rms_rad']['p90'], 3)}",
                     f"{sig(100 * s['ee_rms_m']['median'], 2)} / {sig(100 * s['ee_rms_m']['p90'], 2)}",
                     sci(s["goal_error_m"]["median"], 0),
                     f"{fixed(s['max_step_rad']['median'], 3)} / {fixed(s['max_step_rad']['p90'], 3)}",
                     s["within_limits"], f"{sig(s['ms']['median'], 2)} ({times(s['ms_ratio_to_projection'], 1)})",
                     s["failed"], fixed(s["joint_rms_rad_common_pairs"]["median"], 3)])
        messages = [f[2].split(", which")[0] for f in g["rows"][key]["failed"]]
        for message in sorted(set(messages)):
            failures.append(f"{label}: {messages.count(message)} not planned: {message}.")
    atp = {k: summary[k]["joint_rms_rad_common_pairs"]["median"]
           for k, _ in generalization_labels(g) if k.startswith("atp:")}
    best_atp = min(atp, key=atp.get)
    others = {k: summary[k]["joint_rms_rad_common_pairs"]["median"] for k in BASELINES}
    best_other = min(others, key=others.get)
    gain = 1 - atp[best_atp] / others[best_other]
    target = g["verdict"]["target"]
    skipped = sum(n for style in g["skipped_per_style"].values() for n in style.values())
    labels = dict(generalization_labels(g))
    head = ["method", "joint RMS to the teacher (rad), median / p90", "hand path RMS (cm)", "goal error (m), median",
            "largest step (rad)", "within limits", "ms a plan (x projection)", "not planned",
            f"joint RMS, the {common} common pairs"]
    return "\n\n".join([
        f"The teacher that made the four demonstrations teaches each style at {g['goals']} held-out goals of the bundled "
        f"model's goal region: {g['pairs']} (goal, style) pairs, {skipped} skipped where the teacher cannot teach the "
        "style. Every method gets the goal and the style's demonstration and is compared with the teacher's motion; "
        f"medians / 90th percentiles over the pairs each method planned, the last column over the {common} pairs every "
        "method planned. The reference rows go beyond the baselines the target names.",
        table(head, rows),
        "\n".join(f"- {line}" for line in failures),
        f"Target: the best ATP model's joint RMS on the common pairs at least {fixed(100 * target, 0)} % below the best of "
        f"DMP, ProMP and the projected demonstration — {verdict(gain >= target)}: {labels[best_atp]} "
        f"{fixed(atp[best_atp], 3)} rad against {labels[best_other]} {fixed(others[best_other], 3)} rad, "
        f"**{fixed(100 * gain, 0)} % below**.", *auto_against_rules(summary, others, labels),
        *auto_other_seeds(g, other_seeds)])


def auto_seed_ratios(g: Node) -> tuple[float, float]:
    """A generalization run's (auto over the best of the issue's baselines, auto_hand_path over the hand-path
    rule), medians over that run's common pairs."""
    summary = g["summary"]
    med = {k: summary[k]["joint_rms_rad_common_pairs"]["median"] for k in summary.keys()}
    best = min(med[k] for k in ("dmp", "promp", "projected_demo"))
    return med["atp:auto"] / best, med["atp:auto_hand_path"] / med["hand_path_warp"]


def auto_other_seeds(g: Node, other_seeds: tuple[Node, ...]) -> list[str]:
    """The two auto recipes' ratios on other training seeds (`--variants auto,auto_hand_path --seed N`; their
    common pairs are those of that run), and the median with this run's (seed 0)."""
    if not other_seeds:
        return []
    runs = [g, *other_seeds]
    ratios = [auto_seed_ratios(r) for r in runs]
    def seed(run: Node) -> str:
        words = str(run["command"]).split()
        return words[words.index("--seed") + 1]
    seeds = ", ".join(f"seed {seed(r)}: {fixed(a, 3)}x and {fixed(h, 2)}x" for r, (a, h) in zip(other_seeds, ratios[1:]))
    return [f"Other training seeds of these two (only they trained, so over that run's common pairs): {seeds}. "
            f"Median of seeds 0-{len(runs) - 1}: `auto` {fixed(statistics.median(a for a, _ in ratios), 3)}x "
            f"(target 1.1x), hand path {fixed(statistics.median(h for _, h in ratios), 2)}x (target 1.5x; "
            f"{sum(h > 1.5 for _, h in ratios)} of {len(runs)} seeds over it)."]


def auto_against_rules(summary: Node, others: dict, labels: dict) -> list[str]:
    """The recommended recipe with one goal per kind, on the common pairs: `auto` against the best baseline
    (target at most 1.1x), `auto_hand_path` against the hand-path rule that made its data (at most 1.5x)."""
    out = []
    common = {k: summary[k]["joint_rms_rad_common_pairs"]["median"] for k in summary.keys()}
    if "atp:auto" in common:
        best = min(others, key=others.get)
        ratio = common["atp:auto"] / others[best]
        out.append(f"One goal per kind, `--motion-types auto --goal-fk`: {fixed(common['atp:auto'], 3)} rad, "
                   f"**{fixed(ratio, 3)}x** {labels[best]} (target at most 1.1x — {verdict(ratio <= 1.1)}).")
    if "atp:auto_hand_path" in common and "hand_path_warp" in common:
        ratio = common["atp:auto_hand_path"] / common["hand_path_warp"]
        out.append(f"With `--goal-perturbation hand_path`: {fixed(common['atp:auto_hand_path'], 3)} rad, **{fixed(ratio, 2)}x** "
                   f"the hand-path rule applied with no model ({fixed(common['hand_path_warp'], 3)} rad; target at most "
                   f"1.5x — {verdict(ratio <= 1.5)}).")
    return out


def own_arms(doc: Node) -> str:
    rows, regions = [], []
    for arm in doc["arms"]:
        codes = arm["demo_codes"]
        grouped = codes[0] == codes[1] and codes[2] == codes[3] and codes[0] != codes[2]
        err, plans = arm["raw_goal_error_over_region_m"], arm["plans"]
        losses = ", ".join(fixed(r["final_loss"], 1) for r in arm["restarts"])
        rows.append([f"{arm['arm']} ({arm['dof']} joints, tip `{arm['ee_link']}`)",
                     ", ".join(f"{c} ({label})" for c, label in zip(codes, arm["demo_labels"])),
                     "yes" if grouped else "no", arm["informative_channels"],
                     f"{fixed(100 * err['median'], 2)} cm ({fixed(100 * err['max'], 1)} cm)",
                     of(plans["goals"] - plans["refused"], plans["goals"]), sci(plans["pybullet_goal_error_max_m"]),
                     f"{of(plans['executed_completed'], plans['goals'])}, {sci(plans['executed_goal_error_max_m'])} m",
                     f"{fixed(arm['training_seconds'], 0)} s (final losses {losses})"])
        box = arm["goal_region_box_m"]
        regions.append(f"{arm['arm']}: " + ", ".join(f"{axis} {fixed(lo, 2)}..{fixed(hi, 2)}"
                                                     for axis, (lo, hi) in zip("xyz", box)) + " m")
    head = ["arm", "code of each demonstration", "paper's grouping", "informative z",
            "raw goal error over its region: median (max)", "goals planned", "plans' goal error by PyBullet, max (m)",
            "executed on the simulator: completed, final error max", "training (kept run)"]
    return "\n\n".join([
        "Arms from pybullet_data: four grasps taught from the arm's home, trained from the URDF with "
        f"`{' '.join(doc['flags'])}` ({doc['epochs']} epochs, seed 0), then goals drawn from each model's own "
        "training goals planned (the demonstrations' codes, z = 0), checked with PyBullet's FK of the original URDF "
        "and executed on the simulated arm. No target; the grouping column says whether the two side grasps and "
        "the two top grasps each share a code, distinct from each other.",
        table(head, rows),
        "Goal regions (from the training goals): " + "; ".join(regions) + "."])


# ---------------------------------------------------------------------------------- planner and service

def projection(p: Node) -> str:
    t = p["targets"]
    rows = [["one projection, median", f"**{fixed(p['ours_single_ms_median'], 2)} ms**", f"{t['single_ms']} ms",
             verdict(meets(p["ours_single_ms_median"], t["single_ms"]))],
            ["a batch of 64", f"**{fixed(p['ours_batch64_ms'], 2)} ms**", f"{t['batch64_ms']} ms",
             verdict(meets(p["ours_batch64_ms"], t["batch64_ms"]))],
            ["SLSQP on the same problem, median", f"{fixed(p['slsqp_ms_median'], 0)} ms", "", ""],
            ["SLSQP over ours", f"**{fixed(p['speedup_vs_slsqp'], 0)}x**", f"{t['speedup_vs_slsqp']}x",
             verdict(meets(p["speedup_vs_slsqp"], t["speedup_vs_slsqp"]))],
            ["goal error, largest: ours / SLSQP", f"{sci(p['ours_goal_error_m_max'])} / {sci(p['slsqp_goal_error_m_max'])} m",
             t["goal_error"], f"{verdict(bool(p['met']['error']))} (the bench's judgement: {p['error_comparison']})"]]
    return "\n\n".join([
        f"The goal projection (M-norm distance to the decoded trajectory, goal equality, joint bounds) on "
        f"{p['problems']} goals over the workspace box, against `scipy.optimize.minimize(method=\"SLSQP\")` on the "
        "same problem with analytic gradients.",
        table(["", "measured", "target", ""], rows)])


def service(s: Node) -> str:
    target, rows = s["targets"], []
    labels = (("json_selector", "JSON by selector"), ("msgpack_payload", "msgpack"), ("client_plan", "the Python client"))
    for key, label in labels:
        lat = s["latency"][key]
        rows.append([label, fixed(lat["service"]["p50_ms"], 3), fixed(lat["bare"]["p50_ms"], 3),
                     f"**{fixed(lat['added_p50_ms'], 3)}**", fixed(lat["added_p99_ms"], 3),
                     verdict(lat["added_p50_ms"] <= target["added_p50_ms_max"])])
    tp = s["throughput"]
    ok_tp = tp["service"]["plans_per_s"] >= target["plans_per_s_min"]
    return "\n\n".join([
        "A plan end to end through Zenoh (projection included) against a bare queryable returning a reply of the "
        f"same size, in one run; target: at most {fixed(target['added_p50_ms_max'], 1)} ms added at the p50.",
        table(["encoding", "service p50 (ms)", "bare p50 (ms)", "added p50 (ms)", "added p99 (ms)", "target"], rows),
        f"Throughput with {tp['service']['clients']} concurrent clients: **{fixed(tp['service']['plans_per_s'], 0)} "
        f"plans/s** ({tp['service']['errors']} errors; the bare queryable {fixed(tp['bare']['plans_per_s'], 0)}/s); "
        f"target at least {fixed(target['plans_per_s_min'], 0)} plans/s — {verdict(ok_tp)}. The planner alone, "
        f"one plan: p50 {fixed(s['planner_alone_batch1']['p50_ms'], 3)} ms. Replies: "
        f"{s['reply_bytes']['msgpack']} bytes msgpack, {s['reply_bytes']['json']} bytes JSON."])


def simulator(s: Node) -> str:
    fast, stream = s["fast"], s["realtime_stream"]
    rows = [[i + 1, fixed(r["speedup_client"], 1), fixed(r["speedup_sim"], 1), fixed(r["delivered_fraction"], 3),
             sci(r["final_goal_error_m"])] for i, r in enumerate(fast["runs"])]
    ok = fast["speedup_client_median"] >= s["target_speedup"]
    return "\n\n".join([
        f"A {fixed(s['trajectory_s'], 0)} s trajectory executed in fast mode, as the client sees it and inside the "
        f"simulator; target: at least {fixed(s['target_speedup'], 0)}x real time.",
        table(["run", "x real time (client)", "x real time (simulator)", "states delivered", "final goal error (m)"], rows),
        f"Median **{fixed(fast['speedup_client_median'], 1)}x** as the client sees it — {verdict(ok)}. The state "
        f"stream at a stated {fixed(stream['stated_rate_hz'], 0)} Hz: {fixed(stream['idle']['per_wall_second'], 1)} "
        f"messages a second idle, {fixed(stream['moving']['per_wall_second'], 1)} while moving."])


def cell(c: Node) -> str:
    lat, opens = c["latency"], c["session_open"]
    rows = [[f"{name}: {c['routes'][name]}", fixed(lat[name]["p50_ms"], 3), fixed(lat[name]["p99_ms"], 2),
             fixed(lat[name]["mean_ms"], 3), fixed(opens[name]["p50_ms"], 2)] for name in c["routes"]]
    added = c["added_p50_ms"]
    return "\n\n".join([
        f"The same plan ({c['what']}) through a plain router and through the cell router of `deploy/zenoh/` "
        f"(`{c['configs']['router']}`), interleaved in one run, with a second plain route as the noise floor. "
        "No target.",
        table(["route", "p50 (ms)", "p99 (ms)", "mean (ms)", "opening a session, p50 (ms)"], rows),
        f"Added p50, secured over plain: **{fixed(added['secured_over_plain'], 3)} ms** (ratio "
        f"{fixed(c['p50_ratio_secured_over_plain'], 2)}); TLS alone {fixed(added['tls_over_plain'], 3)} ms; the two "
        f"identical plain routes differ by {fixed(added['plain_control_over_plain'], 3)} ms."])


# -------------------------------------------------------------------------------------------- obstacles

OUTCOMES = ("decoded", "other_final_posture", "restart", "sampled")


def started_from(counts: Node) -> str:
    return ", ".join(f"{k.replace('_', ' ')} {counts[k]}" for k in OUTCOMES if k in counts)


def obstacles_main(o: Node) -> list[list]:
    tm, target = o["time_ms"], o["targets"]
    planned = [r for r in o["rows"] if r["success"]]
    within = sum(bool(r["within_limits"]) for r in planned)
    slsqp = o["slsqp"]
    contacts = sum(r["collision_free_plan"]["contacts"] for r in o["sim"])
    ignoring = ", ".join(str(r["plan_that_ignored_the_scene"]["contacts"]) for r in o["sim"])
    codes = ", ".join(f"`{c}`" for c in o["typed_refusals"]["codes"])
    return [
        ["planned collision-free",
         f"**{of(o['planned_collision_free'], o['scenes'])}** ({started_from(o['started_from'])})",
         f">= {fixed(100 * target['planned_rate'], 0)} %", verdict(o["planned_rate"] >= target["planned_rate"])],
        ["typed refusals", f"{o['typed_refusals']['count']} ({codes})", "", ""],
        ["colliding plans returned as successes", f"**{o['colliding_successes']}** (closest in PyBullet "
         f"{fixed(1000 * o['min_clearance_m']['bullet_min'], 1)} mm; certified >= "
         f"{fixed(1000 * o['min_clearance_m']['min'], 2)} mm)",
         str(target["colliding_successes"]), verdict(o["colliding_successes"] <= target["colliding_successes"])],
        ["goal error of the plans", f"max {sci(o['goal_error_m']['max'])} m, median {sci(o['goal_error_m']['median'])} m; "
         f"{of(within, len(planned))} within the joint limits", f"{fixed(1000 * OBSTACLE_GOAL_TOLERANCE_M, 1)} mm",
         verdict(o["goal_error_m"]["max"] <= OBSTACLE_GOAL_TOLERANCE_M)],
        ["p50 / p99 with obstacles", f"{fixed(tm['obstacles_p50'], 2)} / {sig(tm['obstacles_p99'])} ms", "", ""],
        ["p50 / p99 obstacle-free, same goals", f"{fixed(tm['free_p50'], 2)} / {fixed(tm['free_p99'], 2)} ms", "", ""],
        ["p50 with obstacles over obstacle-free", f"**{times(tm['ratio_p50'])}**", f"<= {fixed(target['time_ratio_p50'], 0)}x",
         verdict(tm["ratio_p50"] <= target["time_ratio_p50"])],
        [f"SLSQP, same cost, goal, bounds and clearances ({slsqp['scenes']} scenes)",
         f"{of(slsqp['success'], slsqp['scenes'])} planned ({slsqp['converged']} converged); p50 "
         f"{fixed(slsqp['p50_ms'] / 1000, 1)} s against ours {fixed(slsqp['ours_p50_ms'], 2)} ms "
         f"({of(slsqp['ours_success'], slsqp['scenes'])} planned): **{fixed(slsqp['speedup_p50'], 0)}x**",
         f">= {fixed(target['slsqp_speedup'], 0)}x", verdict(slsqp["speedup_p50"] >= target["slsqp_speedup"])],
        ["executed on the simulator", f"{len(o['sim'])} plans, {contacts} contacts; the plans that ignored the scene: "
         f"{ignoring} contacts", "no contacts", verdict(contacts == 0)],
    ]


def obstacles_by_outcome(o: Node) -> str:
    rows = []
    for outcome in (*OUTCOMES, "refused"):
        ms = sorted(r["obstacles_ms"] for r in o["rows"]
                    if (r["success"] and r["avoidance"] == outcome if outcome != "refused" else not r["success"]))
        if ms:
            rows.append([outcome.replace("_", " "), len(ms), fixed(statistics.median(ms), 2), sig(ms[-1])])
    planned = sorted(r["obstacles_ms"] for r in o["rows"] if r["success"])
    rows.append(["all plans (refusals left out)", len(planned), fixed(statistics.median(planned), 2), sig(planned[-1])])
    bins = [[name, b["scenes"], fixed(b["p50_ms"], 2), fixed(b["free_p50_ms"], 2), times(b["ratio_p50"], 1)]
            for name, b in o["time_ms"]["by_obstacle_count"].items()]
    return "\n\n".join([table(["obstacles in the scene", "scenes", "p50 (ms)", "obstacle-free p50 (ms)", "ratio"], bins),
                        table(["what the plan started from", "plans", "p50 (ms)", "max (ms)"], rows)])


def obstacles(o: Node, repeats: Node) -> str:
    c, counts = o["config"], [r["obstacles"] for r in o["rows"]]
    runs = repeats["bend_ahead_round"]["runs"]
    ratios = [r["time_ms"]["ratio_p50"] for r in runs]
    within = sum(x <= o["targets"]["time_ratio_p50"] for x in ratios)
    return "\n\n".join([
        f"{o['scenes']} random scenes over the bundled model's goal region, {min(counts)}-{max(counts)} spheres, boxes "
        "and cylinders, the first on the arm's obstacle-free path and the others on it or near it (every obstacle-free "
        f"plan collides in PyBullet: {of(o['free_plans_colliding_in_pybullet'], o['scenes'])}); clearance "
        f"{fixed(1000 * c['clearance_m'], 0)} mm, "
        f"the arm as {c['arm_spheres']} spheres; every plan checked in PyBullet against the URDF's collision geometry "
        f"({c['check_samples_per_interval']} samples per waypoint interval). Targets as in the table.",
        table(["", "measured", "target", ""], obstacles_main(o)),
        obstacles_by_outcome(o),
        f"The stored run above is of the code at {o['meta']['git_revision'] if 'git_revision' in o['meta'] else 'its date'}. "
        f"On 2026-12-15 the benchmark ran {len(runs)} more times with the code at "
        f"{REPEAT_REVISIONS['bend_ahead_round.runs']}, right after that code's stored run (`{repeats.file}`, group "
        "`bend_ahead_round.runs`): p50 ratio "
        f"{', '.join(times(x) for x in ratios)}; "
        f"within the {fixed(o['targets']['time_ratio_p50'], 0)}x target in {of(within, len(runs))}. The machine's "
        "slow spells move this ratio by more than most changes of the planner; "
        "[the repeats](#obstacle-benchmark-repeats) list every run."])


def refused_scenes(now: Node, first: Node, obstacles: Node) -> str:
    planned_now = {r["scene"] for r in obstacles["rows"] if r["success"]}
    rows = []
    for label, doc in ((f"the {now['scenes']} refusals of `bench/results/obstacles.json`", now),
                       ("the refusals of cf83014's run (the first planner with obstacles)", first)):
        solvable = [r["scene"] for r in doc["rows"] if r["solvable"]]
        rows.append([label, doc["scenes"], doc["solvable"], doc["solvable_as_planner_waypoints"],
                     doc["no_free_goal_configuration"], doc["no_path_in_time"],
                     span([r["goal_configurations"] for r in doc["rows"]], str),
                     of(len(planned_now & set(solvable)), len(solvable))])
    return "\n\n".join([
        "The benchmark's refused scenes, checked offline with the planner's own sphere model and certificate and a "
        f"much larger budget: IK for the goal from {now['config']['ik_seeds']} uniform seeds, then RRT-Connect for up "
        f"to {fixed(now['config']['seconds'], 0)} s. A scene with no collision-free posture at the goal among its IK "
        "solutions is strong evidence, not a proof, that no plan exists.",
        table(["scenes", "checked", "with a certified path", "of them as planner waypoints",
               "no collision-free goal posture", "no path in time", "IK solutions per scene",
               "solvable ones planned in `obstacles.json`"], rows)])


def pose(p: Node) -> str:
    acc, tm, sq, sw = p["accuracy"], p["time"], p["slsqp"], p["sweep"]
    rows = []
    for kind, label, tol in (("whole", "whole (goal_orientation)", "0.1 mm and 1 mrad"),
                             ("axis", "an axis (goal_axis, yaw free)", "0.1 mm and 10 mrad")):
        a = acc[kind]
        rows.append([label, f"{a['goals']}", f"{a['reachable_by_ik']}",
                     f"**{of(a['planned_within_tolerance_of_reachable'], a['reachable_by_ik'])}**",
                     f"{a['unreachable_refused_typed']} of {a['goals'] - a['reachable_by_ik']}",
                     f"{sci(a['goal_error_m_max'])} m / {sci(a['angle_rad_max_of_planned'])} rad", tol,
                     verdict(a["share_of_reachable"] >= acc["target_share"])])
    o = p.get("obstacles")
    parts = [
        f"Pose goals over the bundled model's goal region ({p['model']}), each orientation turned "
        f"{fixed(p['turn_deg'][0], 0)}-{fixed(p['turn_deg'][1], 0)} degrees from the decoded one; reachable: an IK of "
        f"the pose from {p['ik_seeds']} seeds uniform over the joint range finds one; judged by PyBullet's FK of the "
        f"URDF; target: at least {fixed(100 * acc['target_share'], 0)} % of the reachable ones planned within the "
        "tolerances, the others refused with the typed error.",
        table(["target", "goals", "reachable by IK", "planned within tolerance", "unreachable refused "
               "(`infeasible_constraints`)", "largest error (PyBullet)", "tolerance", ""], rows),
        f"Time: the whole-orientation plan p50 **{fixed(tm['whole_orientation_p50_ms'], 3)} ms** against "
        f"{fixed(tm['position_only_p50_ms'], 3)} ms for the position-only plan of the same goals in the same run "
        f"(ratio **{fixed(tm['ratio_p50'], 2)}**, target at most {fixed(tm['target_ratio'], 1)} — {verdict(tm['met'])}). "
        f"The projection alone p50 {fixed(sq['ours_projection_p50_ms'], 3)} ms against scipy's SLSQP on the same "
        f"problem {fixed(sq['slsqp_p50_ms'], 0)} ms over {sq['problems']} problems: **{fixed(sq['speedup_p50'], 0)}x** "
        f"(target at least {fixed(sq['target_speedup'], 0)}x — {verdict(sq['met'])}; SLSQP met the pose in "
        f"{of(sq['slsqp_met_the_pose'], sq['problems'])}).",
    ]
    if o is not None:
        orows = [[label, of(o[k]["planned"], o["scenes"]),
                  f"{o[k]['refused_goal_blocked']} ({o[k]['blocked_confirmed']} confirmed)",
                  f"{o[k]['refused_other']}", f"{o[k]['colliding_in_pybullet']}",
                  f"{fixed(o[k]['p50_ms'], 2)} ms", f"{fixed(o[k]['free_p50_ms'], 3)} ms", f"**{fixed(o[k]['p50_ratio'], 1)}x**",
                  verdict(o[k]["met_time"])]
                 for k, label in (("position", "none (position only)"), ("whole", "the free plan's own orientation"),
                                  ("axis", "its hand z axis (yaw free)"))]
        parts += [
            f"With obstacles: the obstacle benchmark's generator (seed {o['seed']}) on this model's goals, planned "
            "without an orientation and with the obstacle-free plan's own final orientation as the goal's. A scene "
            "refused as blocked at the goal is one where the escalation found no collision-free posture of the arm "
            "with the hand at the goal (in that pose) among its IK solutions; confirmed: a second IK of the pose from "
            f"{o['blocked_check_seeds']} seeds uniform over the joint range finds none clear either (the planner's arm "
            "model and certificate). A fixed hand pose leaves a 7-joint arm one degree of freedom at the goal, so "
            "many more scenes are blocked with an orientation than without.",
            table(["orientation", "planned", "refused, goal blocked", "refused, other", "colliding (PyBullet)",
                   "p50 with obstacles", "p50 without", "ratio", f"target at most {fixed(o['target_ratio'], 0)}x"],
                  orows)]
    fixed_run, free_run = sw["orientation_fixed"], sw["orientation_free"]
    parts.append(
        f"The paper's limitation: z1 from {fixed(sw['values'][0], 0)} to {fixed(sw['values'][-1], 0)} at the "
        f"demonstrated goal (c = {sw['code']}). Without an orientation the hand's final orientation moves up to "
        f"{fixed(math.degrees(free_run['final_angle_max_rad']), 1)} degrees from the demonstration's; with it fixed "
        f"every plan ends within **{sci(fixed_run['final_angle_max_rad'])} rad** of it (target "
        f"{sci(sw['targets']['final_angle_rad'])}) while the hand paths still spread **{fixed(100 * fixed_run['mid_motion_spread_m'], 1)} cm** "
        f"mid-motion (target at least {fixed(100 * sw['targets']['mid_motion_spread_m'], 0)} cm) — {verdict(sw['met'])}. "
        "Picture: `docs/pose_sweep.png`.")
    return "\n\n".join(parts)


def follow(f: Node) -> str:
    sc, fo, wh, sg, dm, bad = f["scenario"], f["follow"], f["follow_whole_motions"], f["single"], f["dmp"], f["bad_input"]
    ck = f["checks"]
    mm = lambda m: f"{fixed(m * 1e3, 3)} mm"
    rows = [
        ["hand to the final goal", mm(fo["final_error_m"]), mm(wh["final_error_m"]), mm(sg["final_error_m"]),
         mm(dm["final_error_m"]) if dm.get("executed") else "not executed", f"< {mm(f['targets']['final_error_m'])}",
         verdict(ck["final_error"])],
        ["largest speed / limit (measured)", fixed(fo["max_speed_over_limit_measured"], 2),
         fixed(wh["max_speed_over_limit_measured"], 2), fixed(sg["max_speed_over_limit_measured"], 2),
         fixed(dm.get("max_speed_over_limit_measured", dm["own_max_speed_over_limit"]), 2), "<= 1.02",
         verdict(ck["velocity_limits"])],
        ["largest velocity change per 10 ms of the 100 Hz state stream (measured)", f"{fixed(fo['max_dv_measured_rad_s'], 3)} rad/s "
         f"(**{fixed(f['dv_ratio_measured'], 2)}x**)", f"{fixed(wh['max_dv_measured_rad_s'], 3)} rad/s "
         f"({fixed(f['whole_dv_ratio_measured'], 2)}x)", f"{fixed(sg['max_dv_measured_rad_s'], 3)} rad/s",
         f"{fixed(dm.get('max_dv_measured_rad_s', dm['own_max_dv_rad_s']), 3)} rad/s",
         f"<= {fixed(f['targets']['dv_ratio'], 0)}x the single plan's", verdict(ck["velocity_change"])],
        ["the same, reference", f"{fixed(fo['max_dv_reference_rad_s'], 3)} rad/s",
         f"{fixed(wh['max_dv_reference_rad_s'], 3)} rad/s", f"{fixed(sg['max_dv_reference_rad_s'], 3)} rad/s",
         f"{fixed(dm.get('max_dv_reference_rad_s', dm['own_max_dv_rad_s']), 3)} rad/s", "", ""],
        ["joint RMS to the plan for the final goal from the start", f"{fixed(fo['rms_to_final_goal_plan_rad'], 3)} rad",
         f"{fixed(wh['rms_to_final_goal_plan_rad'], 3)} rad", "", f"{fixed(dm['rms_to_final_goal_plan_rad'], 3)} rad",
         "", ""],
        ["goal put -> arm on its trajectory, p50 / p99", f"**{fixed(fo['latency_ms_p50'], 1)}** / "
         f"{fixed(fo['latency_ms_p99'], 1)} ms", f"{fixed(wh['latency_ms_p50'], 1)} / {fixed(wh['latency_ms_p99'], 1)} ms",
         "", "", f"p50 <= 3 x plan {fixed(fo['plan_ms_p50'], 1)} ms + lead {fixed(fo['lead_ms'], 0)} ms = "
         f"{fixed(fo['latency_target_ms'], 1)} ms", verdict(ck["latency"])],
        ["replans taken / goals put", f"{fo['taken']} / {fo['puts']}", f"{wh['taken']} / {wh['puts']}", "", "", "", ""],
    ]
    off, sv, fl = bad["off_reference"], bad["start_velocity_past_limit"], bad["flood"]
    return "\n\n".join([
        f"A goal {fixed(100 * math.hypot(*sc['move_m']), 0)} cm from its start, moving over "
        f"{fixed(sc['move_for_s'], 1)} s from {fixed(sc['move_after_s'], 1)} s into the motion, put at "
        f"{fixed(sc['put_hz'], 0)} Hz; `atp follow`'s follower (c = {sc['c']}) against the real-time simulator, its "
        "state stream at 100 Hz. *follow*: each replan goes on with the taught motion from its phase "
        "(`constraints.start_phase`); *whole motions*: each replan a whole motion from the arm's state "
        "(`Follower(phase=False)`); *single plan*: the first goal alone, no replans; *DMP*: movement_primitives' "
        "DMP of the demonstration of that type, its goal set to the IK of each goal as it is put, executed on the "
        "same arm.",
        table(["", "follow", "whole motions", "single plan", "DMP", "target", ""], rows),
        f"Bad input: a replacement {fixed(0.2, 1)} rad off the reference is refused (`{off.get('field')}`; the motion "
        f"went on: {off.get('motion_went_on')}); a start velocity twice a joint's limit is refused "
        f"(`{sv.get('code')}`, `{sv.get('field')}`); a goal key flooded with {fl['messages']} goals in "
        f"{fixed(fl['seconds'], 0)} s made {fl['replans']} replans ({fl['taken']} taken), the last goal planned "
        f"and taken {fixed(fl['last_put_to_takeover_ms'], 0)} ms after it was put, the hand "
        f"{mm(fl['final_error_m'])} from it — {verdict(ck['bad_input'])}."])


def ui(u: Node) -> str:
    page, bench, b = u["round_trip_ms_page_client"], u["round_trip_ms_bench_client"], u["breakdown_p50_ms"]
    target = 2 * page["p50"] + u["frame_ms"]["median"]
    rows = [["click -> plan drawn (the frame that draws arm, hand path and status has rendered)",
             f"**{fixed(u['drawn_ms']['p50'], 1)} ms**", f"{fixed(u['drawn_ms']['p90'], 1)} ms"],
            ["click -> status shown (the plan's messages applied)", f"{fixed(u['shown_ms']['p50'], 1)} ms",
             f"{fixed(u['shown_ms']['p90'], 1)} ms"],
            ["round trip of the page's plan query", f"**{fixed(page['p50'], 2)} ms**", f"{fixed(page['p90'], 2)} ms"],
            ["the same requests from the bench process", f"{fixed(bench['p50'], 2)} ms", f"{fixed(bench['p90'], 2)} ms"]]
    return "\n\n".join([
        f"From a click on the z1 slider to the new plan drawn, {u['changes']} changes, against the plan's round trip "
        f"through zenoh in the same run ({u['browser']}; load average {fixed(u['load_average_1min'], 1)}). "
        f"Target: {u['target']}.",
        table(["", "p50", "p90"], rows),
        f"Target {fixed(target, 1)} ms — {verdict(u['drawn_ms']['p50'] <= target)} (drawn is "
        f"{fixed(u['drawn_ms']['p50'] / page['p50'], 1)}x the round trip). Where the p50 goes: "
        f"{fixed(b['input_to_sent_ms'], 1)} ms in the widget, {fixed(b['sent_to_received_ms'], 1)} ms from the page's "
        f"message to the reply arriving, {fixed(b['received_to_shown_ms'], 1)} ms to the frame that applies it, "
        f"{fixed(u['render_ms_p50']['frame_a'], 1)} ms rendering that frame (software WebGL). How drawn is detected: "
        f"{u['how_drawn_is_detected']}."])


# ------------------------------------------------------------------------------------------ experiments

REPEAT_REVISIONS = {  # the code each group of obstacles_repeats.json ran, as the groups' notes name it
    "runs": "79a712f", "previous.runs": "b578547", "previous.a23459b": "a23459b", "previous.5d6dc99": "5d6dc99",
    "next_round.runs": "ffe4268", "bend_ahead_round.runs": "5a9f3c0", "bend_ahead_round.compiled_timing": "07e9006",
    "bend_ahead_round.bend_ahead": "d13225d",
}


def repeat_groups(node: Node, path: str = "") -> list[tuple[str, list[Node]]]:
    """(group path, runs) of obstacles_repeats.json: a list of runs, or one run (an object with "time_ms")."""
    groups = []
    for key, value in node.items():
        where = f"{path}.{key}" if path else key
        if isinstance(value, Node) and isinstance(value.value, list):
            groups.append((where, list(value)))
        elif isinstance(value, Node) and "time_ms" in value:
            groups.append((where, [value]))
        elif isinstance(value, Node):
            groups += repeat_groups(value, where)
    return groups


def repeats(rep: Node) -> str:
    rows = []
    for group, runs in repeat_groups(rep):
        for i, r in enumerate(runs):
            rev = REPEAT_REVISIONS.get(group) or r.get("revision", "see the note")
            t = r["time_ms"]
            rows.append([f"`{group}`", rev, r.get("order", i + 1), r["planned_collision_free"],
                         started_from(r["started_from"]), fixed(t["obstacles_p50"], 2), fixed(t["free_p50"], 2),
                         times(t["ratio_p50"])])
    return "\n\n".join([
        "Summaries of runs of the obstacle benchmark (the same 100 scenes), back to back, grouped by the code they "
        "ran; the file's notes say when each group ran and why it was run.",
        table(["group", "code", "run", "planned", "started from", "p50 with obstacles (ms)", "obstacle-free p50 (ms)",
               "ratio"], rows)])


def avoidance_variants(what: str, *docs: Node) -> str:
    rows = []
    for doc in docs:
        variants = doc["variants"]
        for name, v in variants.items():
            out = v["outcomes"]
            refused = sum(n for k, n in out.items() if k not in OUTCOMES)
            by = v["p50_ms_by_obstacles"]
            rows.append([Path(doc.file).stem.removeprefix("avoidance_"), doc["config"]["seed"],
                         f"`{name}`" if name != "as is" else "as is", fixed(v["p50_ms"], 2),
                         times(v["p50_against_free_p50"]), times(v["per_scene_ratio_to_first"], 3), fixed(v["mean_ms"], 1),
                         " / ".join(fixed(by[k], 1) for k in by.keys()),
                         *(out.get(k, 0) for k in OUTCOMES), refused])
    return "\n\n".join([
        what + " Each seed draws 100 scenes with bench_obstacles' generator; every scene is planned whole under each "
        "variant in alternated rounds, a scene's time the best of its rounds. \"as is\" is the code the run was made "
        "on; the per-scene ratio is against the first variant of the same seed.",
        table(["file", "seed", "variant", "p50 (ms)", "p50 over obstacle-free", "per-scene ratio", "mean (ms)",
               "p50 by obstacle count (ms)", "decoded", "other final posture", "restart", "sampled", "refused"], rows)])


def against_base(*docs: Node) -> str:
    rows = [[d["base"], f"{d['planned']['base']} / {d['planned']['this']}", d["both_planned"],
             f"**{fixed(d['median_ratio_this_over_base_both_planned'], 3)}**",
             f"{fixed(d['p50_ms']['base'], 2)} -> {fixed(d['p50_ms']['this'], 2)}",
             f"{sig(d['p99_ms']['base'])} -> {sig(d['p99_ms']['this'])}", len(d["both_refuse"])] for d in docs]
    return "\n\n".join([
        "The stored scenes planned by a base revision and by the tree of the time, in alternating subprocesses, per "
        "scene the best of the runs; a ratio below 1 is faster than the base.",
        table(["base", "planned (base / this)", "both planned", "median per-scene ratio, this over base",
               "p50 (ms)", "p99 (ms)", "both refuse"], rows)])


def free_path(f: Node) -> str:
    labels = (("single_ms", "one request (8 goals)"), ("batch64_ms", "64 requests at once"),
              ("wire_one_ms", "one plan through the service's request translation and reply"))
    rows = [[label, fixed(f["best_ms"]["base"][k], 3), fixed(f["best_ms"]["this"][k], 3),
             f"**{times(f['ratio_this_over_base'][k])}**"] for k, label in labels]
    return "\n\n".join([
        f"Obstacle-free plans of the tree of the time against {f['base']}, in alternating subprocesses (the best of "
        f"{len(f['runs']['this'])} runs each); below 1x is faster.",
        table(["plan", f"{f['base']} (ms)", "this (ms)", "ratio"], rows)])


def ui_window(big: Node, small: Node) -> str:
    def col(u):
        return [fixed(u["drawn_ms"]["p50"], 1), fixed(u["shown_ms"]["p50"], 1), fixed(u["render_ms_p50"]["frame_a"], 1),
                fixed(u["round_trip_ms_page_client"]["p50"], 2), fixed(u["target_ms"], 1),
                verdict(u["drawn_ms"]["p50"] <= u["target_ms"]), fixed(u["load_average_1min"], 1)]
    names = ["drawn p50 (ms)", "shown p50 (ms)", "frame render p50 (ms)", "round trip p50 (ms)", "target (ms)",
             "target", "load average"]
    rows = [[n, a, b] for n, a, b in zip(names, col(big), col(small))]
    return "\n\n".join([
        "The tuning page's latency benchmark in two window sizes (the render is software WebGL, so its cost grows "
        "with the canvas).",
        table(["", big["browser"].rsplit("window ", 1)[-1], small["browser"].rsplit("window ", 1)[-1]], rows)])


def ui_against(u: Node) -> str:
    keys = (("drawn_ms", "click -> drawn"), ("shown_ms", "click -> shown"),
            ("next_frame_ms", "click -> next frame's callbacks"),
            ("frame_a_render_ms", "render of the frame that applies the plan"), ("round_trip_ms", "round trip"))
    rows = [[label, fixed(u["base"][k], 1), fixed(u["this"][k], 1), fixed(u["this"][k] / u["base"][k], 2)]
            for k, label in keys]
    return "\n\n".join([
        f"The page of {u['this_revision']} against {u['base_revision']}'s, in alternating blocks of "
        f"{u['changes_per_block']} changes on one service ({u['rounds']} blocks each; {u['browser']}); p50s.",
        table(["", f"{u['base_revision']} (ms)", f"{u['this_revision']} (ms)", "ratio"], rows),
        f"Drawn p50 ratio **{fixed(u['drawn_ratio_this_over_base'], 2)}**."])


def ui_frame(u: Node) -> str:
    rows = [[name, fixed(ms, 1)] for name, ms in u["frame_ms_median"].items()]
    parts = ", ".join(f"{name} {fixed(ms, 1)} ms" for name, ms in u["part_costs_ms"].items())
    return "\n\n".join([
        f"One frame of the tuning page rendered at an uncapped frame rate ({u['browser']}), with each part left out in "
        f"turn; medians of {u['reps']} alternated repetitions.",
        table(["scene", "frame (ms)"], rows),
        f"Each part's cost (the page less the page without it): {parts}."])


# ------------------------------------------------------------------------------------------- the document

def avoidance_files(stem: str, extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    return tuple(f"experiments/avoidance_{stem}_seed{n}.json" for n in range(4)) + extra


SECTIONS = (  # (title, render function, files it reads, experiment?)
    ("Grouping of the demonstrations", grouping, tuple(f for _, f in GROUPING_ROWS), False),
    ("Grouping over ten seeds", grouping_ten_seeds, tuple(f for row in TEN_SEED_ROWS for f in row[1:]), False),
    ("Kinds of motion, found", kinds_found, ("grouping_auto.json",), False),
    ("Generalization to new goals", generalization, ("generalization.json",
                                                     "experiments/generalization_auto_seed1.json",
                                                     "experiments/generalization_auto_seed2.json"), False),
    ("A family taught at several goals", family, ("family.json",), False),
    ("Training time", training, ("training.json", "experiments/training_goal_fk.json"), False),
    ("Arms the project does not ship", own_arms, ("own_arms.json",), False),
    ("Projection", projection, ("projection.json",), False),
    ("Service latency and throughput", service, ("service.json",), False),
    ("Simulator speed", simulator, ("sim.json",), False),
    ("Secured cell", cell, ("cell.json",), False),
    ("Obstacles", obstacles, ("obstacles.json", "experiments/obstacles_repeats.json"), False),
    ("Refused obstacle scenes", refused_scenes, ("obstacles_feasibility.json",
                                                 "experiments/obstacles_feasibility_first_version.json", "obstacles.json"), False),
    ("Pose goals", pose, ("pose.json",), False),
    ("Moving goals", follow, ("follow.json",), False),
    ("Tuning page latency", ui, ("ui.json",), False),
    ("Obstacle benchmark repeats", repeats, ("experiments/obstacles_repeats.json",), True),
    ("Avoidance variants: bent motions after one iteration, and the hold", partial(avoidance_variants,
     "The bent motions made after one iteration of the decoded motion and joining the second (BEND_AHEAD), with "
     "the hold for a decoded motion closing in, against the code before them (the first variant) and the hold's "
     "parts left out."), avoidance_files("bend_ahead"), True),
    ("Avoidance variants: CHOMP buffer", partial(avoidance_variants,
     "Other widths of the obstacle cost's buffer (BUFFER_M) against the one in use."),
     avoidance_files("buffer", ("experiments/avoidance_buffer_seed0_smaller.json",)), True),
    ("Avoidance variants: joining after one iteration", partial(avoidance_variants,
     "The other final postures joining after one lone iteration of the decoded motion instead of two "
     "(GOAL_POSTURE_AFTER=1), without the later bending ahead."), avoidance_files("goal_posture_after"), True),
    ("Avoidance variants: bent motions joining at first", partial(avoidance_variants,
     "Three bent motions joining the decoded one at first (GOAL_POSTURE_TRACKS_FIRST=3) against one."),
     avoidance_files("tracks"), True),
    ("Obstacle plans against a base revision", against_base, ("experiments/obstacles_against_4dcd77f.json",
                                                              "experiments/obstacles_against_base.json"), True),
    ("Obstacle-free plans against a base revision", free_path, ("experiments/free_path.json",), True),
    ("Tuning page in a smaller window", ui_window, ("ui.json", "experiments/ui_700x450.json"), True),
    ("Tuning page against a base revision", ui_against, ("experiments/ui_against_base.json",), True),
    ("Tuning page frame cost", ui_frame, ("experiments/ui_frame.json",), True),
)


def contents() -> str:
    def entries(experiment: bool) -> str:
        return "\n".join(f"  - [{title}](#{anchor(title)})" for title, _, _, e in SECTIONS if e == experiment)
    return ("Contents:\n- Benchmarks\n" + entries(False) + "\n- Experiments (variants, per-seed sweeps, repeats, "
            "comparisons against a base revision): their files are in `bench/results/experiments/`\n" + entries(True))


def render(folder: Path = RESULTS) -> str:
    """docs/results.md's text from the results folder (raises ReportError naming a missing file or key)."""
    results = Results(folder)
    parts = [f"*Generated by `{COMMAND}` from `bench/results/`; do not edit by hand.*", "# Benchmark results",
             contents()]
    for title, fn, files, _ in SECTIONS:
        docs = [results[f] for f in files]
        parts.append(f"## {title}\n\n{fn(*docs)}\n\n{sources(docs)}")
    return "\n\n".join(parts) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", type=Path, default=RESULTS, help="the results folder (default bench/results)")
    ap.add_argument("--out", type=Path, default=OUT, help="the document (default docs/results.md)")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 with a diff if --out differs")
    args = ap.parse_args(argv)
    try:
        text = render(args.results)
    except ReportError as e:
        print(f"bench.report: {e}", file=sys.stderr)
        return 2
    if args.check:
        current = args.out.read_text() if args.out.is_file() else ""
        if current == text:
            return 0
        sys.stdout.writelines(difflib.unified_diff(current.splitlines(True), text.splitlines(True),
                                                   str(args.out), f"{args.out} as {COMMAND} writes it"))
        print(f"\n{args.out} is not what the JSON gives: run `{COMMAND}`", file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
