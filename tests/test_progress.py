"""The one progress protocol: what each stage reports through it (phases, counts, figures),
checked on the smoke config against the stage's own manifest."""

from conftest import SMOKE

from exo.core.progress import Prefixed, Silent
from exo.pipeline.load import load_config


class Recorder(Silent):
    def __init__(self):
        self.events = []

    def start(self, phase, total, done=0):
        self.events.append(("start", phase, total, done))

    def advance(self, done, **figures):
        self.events.append(("advance", done, figures))

    def note(self, message):
        self.events.append(("note", message))


def test_gen_data_reports_every_rollout_and_the_samples_so_far(root):
    from stages import gen_data

    rec = Recorder()
    _, m = gen_data.run(load_config(SMOKE), workers=1, root=root, progress=rec)
    assert rec.events[0] == ("start", "rollouts", m["runs"], 0)
    advances = [e for e in rec.events if e[0] == "advance"]
    assert [e[1] for e in advances] == list(range(1, m["runs"] + 1))
    assert advances[-1][2]["samples"] == m["samples"]
    again = Recorder()
    _, cached = gen_data.run(load_config(SMOKE), workers=1, root=root, progress=again)
    assert cached["cached"] and again.events == []  # a cache hit does no work to report


def test_training_reports_loading_then_every_epoch_with_its_figures(root, pipeline):
    from stages import train

    rec = Recorder()
    cfg = load_config(SMOKE, ["dnn.epochs=3"])
    _, m = train.run(cfg, dataset=pipeline["dataset"], root=root, progress=rec)
    assert [e[:3] for e in rec.events[:3]] == [("start", "loading data", 1), ("advance", 1, {}),
                                               ("start", "epochs", 3)]
    epochs, final = rec.events[3:-1], rec.events[-1]
    assert [e[1] for e in epochs] == [1, 2, 3] == list(range(1, m["epochs"] + 1))
    assert set(epochs[-1][2]) == {"train_mse_pct", "val_mse_pct", "epoch_s"}
    # then the final model's own figures, the summary's (not the loss before Rprop's step)
    assert final[0] == "note" and f"train {m['final_train_mse_pct']:.4f} %" in final[1]
    assert f"validation {m['final_val_mse_pct']:.4f} %" in final[1]


def test_prefixed_names_the_phase_and_passes_the_rest_on():
    rec = Recorder()
    p = Prefixed(rec, "round 2: ")
    p.start("rollouts", 5, 1)
    p.advance(2, samples=10)
    p.note("n")
    assert rec.events == [("start", "round 2: rollouts", 5, 1), ("advance", 2, {"samples": 10}),
                          ("note", "n")]
