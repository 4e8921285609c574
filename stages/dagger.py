"""``exo dagger``: dataset aggregation, as OCS2's MPC-Net does for its policies.

Round ``r`` (1..``dagger.rounds``) takes the model of round ``r − 1`` (round 0: ``exo
train``'s) and

1. rolls the learned controller (``dagger.controller``) out on conditions drawn as
   ``dagger.sampling`` says (seed ``dagger.sampling.seed + r``); at every state it visits the
   NMPC solves too, seeing the learner's last output as the previously applied torque,
   and its solution is the label (the expert never drives).  The labelled states are a
   dataset of gen-data's format (``driver`` attribute: the learner), a cached artifact of
   its own, resumable and parallel like gen-data (:func:`exo.learn.rollouts.build_dataset`);
2. retrains on the gen-data set plus every round's so far, warm-started from the previous
   model (its weights and scalers) for ``dagger.epochs`` epochs: an ``exo train`` artifact;
3. when ``dagger.evaluate_rounds``, evaluates the learned controllers on the population
   (the per-round robustness envelope of the report).

Layout::

    <artifacts>/dagger-round/<key>/dataset.h5    round r's labelled states (+ manifest)
    <artifacts>/train/<key>/                     round r's model
    <artifacts>/dagger/<key>/summary.json        per round: dataset and model keys, samples,
                                                 MSEs, and the population envelope and goals
                                                 of the learned controllers

A round's key covers the config fields the rollouts read, ``dagger``, the previous model's
hash and every earlier dataset's content hash, so each round is cached on its own.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from exo.config.names import LEARNED
from exo.core.errors import ExoError
from exo.core.parallel import Executor
from exo.core.progress import SILENT, Prefixed, Progress
from exo.data.dataset import dataset_hash
from exo.data.plan import sample_plan
from exo.evaluate import population
from exo.learn.rollouts import Learner, build_dataset
from exo.learn.training import train
from exo.net.policy import load_policy, model_hash
from exo.pipeline.keys import round_key, round_train_config, summary_key
from exo.pipeline.load import ExoConfig
from exo.pipeline.stage_graph import DAGGER, DAGGER_ROUND


def _learned_only(cfg: ExoConfig) -> ExoConfig:
    ev = cfg.evaluation
    pop = ev.population.model_copy(update={"controllers": [c for c in ev.population.controllers
                                                           if c in LEARNED]})
    return cfg.model_copy(update={"evaluation": ev.model_copy(update={"population": pop})})


def run(cfg: ExoConfig, *, dataset: Path, model: Path, workers: int | None = None,
        executor: str = "local", scheduler: str | None = None, force: bool = False,
        root: Path | None = None, progress: Progress = SILENT) -> tuple[Path, dict]:
    """Run (or reuse) every round; return the summary folder and its manifest.  Rollouts
    and population tasks run on ``executor`` (local processes or a Dask cluster, one
    connection for every round).  Each round's phases reach ``progress`` as ``round r:
    rollouts``, ``… epochs`` and ``… population``."""
    ex = Executor(executor, workers, scheduler)
    with ex:
        return _run(cfg, dataset, model, ex, force, root, progress)


def _run(cfg: ExoConfig, dataset: Path, model: Path, ex: Executor, force: bool,
         root: Path | None, progress: Progress) -> tuple[Path, dict]:
    if cfg.dagger.rounds < 1:
        raise ExoError("dagger.rounds: 0 rounds configured; set dagger.rounds (e.g. "
                       "to 2) or use configs/population.yaml")
    tcfg = round_train_config(cfg)
    datasets, models = [Path(dataset)], [Path(model)]
    hashes = [dataset_hash(datasets[0])]
    rounds = [{"round": 0, "dataset": str(datasets[0]), "model": str(models[0]),
               "model_hash": model_hash(models[0])}]
    t0 = time.perf_counter()
    for r in range(1, cfg.dagger.rounds + 1):
        policy, meta = load_policy(models[-1], cfg)
        learner = Learner(cfg.dagger.controller, policy, meta["input_set"], model_hash(models[-1]))
        specs = sample_plan(cfg, cfg.dagger.sampling, cfg.dagger.sampling.seed + r)
        key = round_key(cfg, r, learner.key, hashes)
        in_round = Prefixed(progress, f"round {r}: ")
        folder, man = build_dataset(
            DAGGER_ROUND.open(key, root, progress=in_round), cfg, specs, learner=learner,
            upstream={"model": learner.key, "datasets": "+".join(hashes)},
            executor=ex, force=force, progress=in_round)
        if man.get("replaced_damaged_artifact"):
            progress.note(f"round {r}: rebuilt the damaged {folder} "
                          f"({'; '.join(man['replaced_damaged_artifact'])})")
        datasets.append(folder / "dataset.h5")
        hashes.append(man["content_hash"])
        mfolder, mman = train(tcfg, dataset=list(datasets), init=models[-1], force=force,
                              root=root, progress=in_round)
        models.append(mfolder)
        rounds.append({"round": r, "dataset": str(datasets[-1]), "samples": man["samples"],
                       "diverged_runs": man["diverged_runs"],
                       "solver_failures": man["solver_failures"], "model": str(mfolder),
                       "model_hash": model_hash(mfolder),
                       "final_train_mse_pct": mman["final_train_mse_pct"],
                       "final_val_mse_pct": mman["final_val_mse_pct"]})
    skey = summary_key(cfg, [r["model_hash"] for r in rounds])
    with DAGGER.open(skey, root, progress=progress) as stage:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached
        work = stage.begin()
        if cfg.dagger.evaluate_rounds:
            lcfg = _learned_only(cfg)
            for entry, m in zip(rounds, models, strict=True):
                r = entry["round"]
                policy, meta = load_policy(m, cfg)
                pop = population.run(lcfg, policy, meta["input_set"], work / f"round-{r}",
                                     ex, Prefixed(progress, f"round {r}: "))
                entry["envelope"] = pop["envelope"]
                entry["cells"] = [{"cell": c["cell"], "controllers": c["controllers"]}
                                  for c in pop["cells"]]
        summary = {"rounds": rounds, "controller": cfg.dagger.controller,
                   "wall_time_s": time.perf_counter() - t0}

        def build(tmp: Path) -> dict:
            (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
            return {"rounds": len(rounds) - 1, "final_model": str(models[-1]),
                    "wall_time_s": summary["wall_time_s"]}

        return stage.folder, stage.publish(build, cfg=cfg,
                                           upstream={"models": [r["model_hash"] for r in rounds]})


def read_summary(folder: Path) -> dict:
    return json.loads((Path(folder) / "summary.json").read_text())
