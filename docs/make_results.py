"""Write the README's results block and docs/results.md from the artifacts (``make docs``).

    python docs/make_results.py [CONFIG ...]   (default: paper, population, realistic)

For each config whose report is in the store (``exo report`` has run on it), its section of
docs/results.md — between ``<!-- results:NAME:start -->`` and ``<!-- results:NAME:end -->``
— is rewritten from the evaluation's ``metrics.json``, the model's manifest and, when there,
the config's certificate, with the same table builders as ``exo report`` (exo.report.summaries,
exo.report.goals), so the two cannot disagree; the paper config also rewrites the README's block
between ``<!-- results:start -->`` and ``<!-- results:end -->``.  A config without a report is
left as it was and said so.  Every section states the commit it was written at, the version
and the machine the artifacts came from.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from exo.core.errors import ExoError  # noqa: E402
from exo.data.dataset import dataset_hash, expert_by_step  # noqa: E402
from exo.pipeline.keys import (  # noqa: E402
    certify_folders,
    dataset_path,
    evaluate_folder,
    model_folder,
    report_folder,
)
from exo.pipeline.load import load_config  # noqa: E402
from exo.report.goals import goals, population_goals  # noqa: E402
from exo.report.summaries import (  # noqa: E402
    certificate_caption,
    certificate_table,
    controllers_table,
    envelope_share_table,
    envelope_table,
    margins_table,
    paper_table,
    population_caption,
    recorded_table,
    world_table,
)

COMMANDS = {"paper": "make reproduce", "population": "make population",
            "realistic": "make realistic", "leaning": "make leaning"}


def _table(head: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def _goals(rows, expected: bool = True) -> str:
    return _table(["goal", "measured", "met"],
                  [[g, m, "yes" if ok else ("**NO**" if expected else "no")] for g, m, ok in rows])


def _commit() -> str:
    def git(*args):
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True).stdout
    sha = git("rev-parse", "--short", "HEAD").strip() or "unknown"
    return sha + (" (with uncommitted changes)" if git("status", "--porcelain").strip() else "")


def gather(config: Path) -> dict:
    """What a section is made of, or ExoError when an artifact is missing."""
    cfg = load_config(config)
    model = model_folder(cfg)
    ev = evaluate_folder(cfg, model)
    report_folder(cfg)  # the report must exist: the section is what it reported
    metrics = json.loads((ev / "metrics.json").read_text())
    tman = json.loads((model / "manifest.json").read_text())
    eman = json.loads((ev / "manifest.json").read_text())
    certs = [json.loads((f / "certificate.json").read_text()) for f in certify_folders(cfg, model)]
    ds = dataset_path(cfg)
    by_step = (expert_by_step(ds) if ds.is_file() and dataset_hash(ds) == tman.get("dataset_hash")
               else None)
    dman = (json.loads((ds.parent / "manifest.json").read_text())
            if (ds.parent / "manifest.json").is_file() else {})
    return {"cfg": cfg, "metrics": metrics, "tman": tman, "eman": eman, "certs": certs,
            "by_step": by_step, "dman": dman}


def stage_times(g: dict) -> str:
    """What each stage of the pipeline took, from its manifest (the machine may have been
    shared: the manifests say on what CPU)."""
    d, t, e = g["dman"], g["tman"], g["eman"]
    parts = []
    if d.get("generation_wall_time_s"):
        parts.append(f"gen-data {d['generation_wall_time_s'] / 60:.1f} min of rollouts "
                     f"({d.get('samples_per_s', 0):,.0f} samples/s) and "
                     f"{(d['wall_time_s'] - d['generation_wall_time_s']) / 60:.1f} min writing "
                     "the dataset")
    if t.get("train_wall_s"):
        parts.append(f"train {t['train_wall_s'] / 60:.1f} min ({t['epochs']} epochs, median "
                     f"{t['epoch_seconds_median']:.1f} s)")
    if e.get("wall_time_s"):
        parts.append(f"evaluate {e['wall_time_s'] / 60:.1f} min")
    return ("Stage times (each artifact's manifest.json): " + "; ".join(parts) + "."
            if parts else "")


def provenance(g: dict, config: Path) -> str:
    m = g["eman"]
    return (f"From the artifacts of `{COMMANDS.get(g['cfg'].name, 'exo report')}` "
            f"(`{config.relative_to(REPO)}`: exo {m.get('version')}, evaluated "
            f"{m.get('created', '?')[:10]} on "
            f"{g['metrics'].get('cpu', '?')}); written by `make docs` at commit {_commit()}.")


def readme_block(g: dict, config: Path) -> str:
    metrics, tman = g["metrics"], g["tman"]
    pop = metrics["population"]
    return "\n\n".join([
        provenance(g, config),
        _table(*paper_table(metrics, tman)),
        "Goals (each with what was measured; a NO is a miss, reported as it is):",
        _goals(goals(metrics, tman)),
        f"The population ({population_caption(pop)}):",
        _table(*envelope_table(pop)),
    ])


def section(g: dict, config: Path) -> str:
    metrics, tman = g["metrics"], g["tman"]
    pop = metrics["population"]
    parts = [f"## Results of `{COMMANDS.get(g['cfg'].name, 'exo report')}` "
             f"({config.relative_to(REPO)})", provenance(g, config), stage_times(g),
             _table(*paper_table(metrics, tman)), _goals(goals(metrics, tman)),
             "Every controller on the unseen case:", _table(*controllers_table(metrics)),
             *(["Recorded squats (`evaluation.recorded`, docs/motion.md):",
                _table(*recorded_table(metrics))] if metrics.get("recorded") else []),
             *(_expert(g["by_step"]) if g["by_step"] else []),
             f"The population ({population_caption(pop)}):", _table(*envelope_table(pop))]
    world = metrics.get("world") or {}
    if "ideal" in world:
        parts += ["The same population in the ideal world and in this one (the same model), "
                  "with the assistance error against the true person:",
                  _table(*world_table(metrics))]
    if "margins" in world:
        m = world["margins"]
        parts += [f"Robustness margins (`world.study.margins`, exo.evaluate.margins: {m['cells']} "
                  f"bodies, one {m['cycle_time']:g} s squat each; the margin is the hardest "
                  f"setting held on {m['share']:.0%} of them with every easier one):",
                  _table(*margins_table(m))]
    known = envelope_share_table(metrics, pop)
    if known is not None:
        parts += ["Steps at which the network's input was outside its training envelope "
                  "(the guard's test):", _table(*known)]
    pgoals = population_goals(pop)
    if pgoals:
        parts += ["Population goals:", _goals(pgoals)]
    for cert in g["certs"]:
        parts += [certificate_caption(cert) + " (`exo certify`):",
                  _table(*certificate_table(cert)),
                  " ".join(f"{n}: {c['claim']}." for n, c in cert["controllers"].items())]
    return "\n\n".join(parts)


def _expert(by_step: dict) -> list[str]:
    """The expert per control step over the training data, as the report has it."""
    from stages.report import expert_blocks

    _, (_, text), (_, head, rows) = expert_blocks(by_step)
    return [text, _table(head, rows)]


def replace_between(text: str, start: str, end: str, body: str) -> str:
    pat = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    if not pat.search(text):
        raise SystemExit(f"error: markers {start} … {end} not found")
    return pat.sub(lambda _: f"{start}\n{body}\n{end}", text)


def main(argv: list[str], results: Path = REPO / "docs" / "results.md",
         readme: Path = REPO / "README.md") -> int:
    configs = [Path(a).resolve() for a in argv] or [REPO / "configs" / f"{n}.yaml"
                                                    for n in COMMANDS]
    text, rtext = results.read_text(), readme.read_text()
    for config in configs:
        name = config.stem
        try:
            g = gather(config)
        except ExoError as exc:
            print(f"{name}: left as it was ({exc.lines()[0]})")
            continue
        text = replace_between(text, f"<!-- results:{name}:start -->",
                               f"<!-- results:{name}:end -->", section(g, config))
        if name in ("paper", "smoke") and "<!-- results:start -->" in rtext:
            rtext = replace_between(rtext, "<!-- results:start -->", "<!-- results:end -->",
                                    readme_block(g, config))
        print(f"{name}: written from {g['eman'].get('key', '?')}")
    results.write_text(text)
    readme.write_text(rtext)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
