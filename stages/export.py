"""``exo export``: the trained controller as dependency-free C99, proven equal to the one
evaluated.

Layout under ``<artifacts>/export/<key>/`` (``key`` covers the model's files, the
``hybrid`` section, the strap lever arms, the precision, the format and the package version)::

    exo_hybrid.h    the API, every input (name, unit, order), the gains, the lever arms,
                    the training envelope (per-input min/max) and the model hash
    exo_hybrid.c    the network with its scalers folded in as ``static const`` arrays and
                    Eq. 10's PI law with the config's anti-windup and saturation, the code
                    being the shared part of ``exo/native/csrc/policy.c`` (the evaluated one) in
                    the export's precision; needs only <math.h>; no allocation, no global
                    mutable state (the integral lives in a caller-owned
                    ``exo_hybrid_state``)
    example.c       a ten-line program that runs one step
    manifest.json   flash bytes (weights), RAM bytes (state + scratch), multiply-adds per
                    step, and, after ``--verify``, the replay figures

``verify`` compiles the export with the system compiler, replays the observations that
``exo evaluate`` recorded for the hybrid and NMPC-DNN on the unseen case, and compares the
exported T_R step by step with the evaluated controller's; it also times the C step in a
loop compiled with the export (ns per call).  The files' text: :mod:`exo.export.c_export`; the
replay: :mod:`exo.export.export_check`; ONNX: :mod:`exo.export.onnx_export`.
"""

from __future__ import annotations

from pathlib import Path

from exo.core.artifacts import check_cached
from exo.core.errors import ExoError, Hint
from exo.export.c_export import CTYPE, render, sizes
from exo.export.export_check import replay, time_step
from exo.export.onnx_export import export_onnx, replay_onnx
from exo.export.server_c import SERVER_FORMAT, render_server
from exo.native.cbuild import find_compiler
from exo.net.policy import load_policy, model_hash, plant_warning
from exo.pipeline.keys import evaluate_key
from exo.pipeline.load import ExoConfig
from exo.pipeline.stage_graph import EVALUATE, EXPORT

FORMATS = ("c", "onnx", "all")


def export_key(cfg: ExoConfig, model_hash: str, precision: str, fmt: str) -> str:
    """The model, the PI law's gains and lever arms, the precision and the format."""
    # float32's tanh became a rational function (its text changed; float64's did not)
    return EXPORT.key(cfg, model=model_hash, lever_arm=list(cfg.straps.lever_arm),
                      precision=precision, format=fmt,
                      tanh="rational" if precision == "float32" else None)


def unseen_results(cfg: ExoConfig, model: Path, root: Path | None = None) -> Path:
    """The ``results.h5`` ``verify`` replays: the unseen case of ``model``'s evaluation,
    from a full ``exo evaluate`` or an ``exo evaluate --only unseen`` (a few seconds), the
    first found; a one-line error naming the shorter command otherwise."""
    for only in (None, "unseen"):
        folder = EVALUATE.folder(evaluate_key(cfg, model, only), root)
        if check_cached(folder).manifest is not None and (folder / "results.h5").is_file():
            return folder / "results.h5"
    raise ExoError(f"verify: no evaluation of the unseen case of {model} in the store "
                   f"({EVALUATE.folder(evaluate_key(cfg, model, 'unseen'), root)})",
                   argument="verify", hint=Hint("evaluate", args=("--only", "unseen")))


def check_options(precision: str, fmt: str, with_server: bool) -> None:
    """The export's own options, before any model is looked up (one line each)."""
    if precision not in CTYPE:
        raise ExoError(f"precision: must be float32 or float64 (got {precision!r})",
                       argument="precision")
    if fmt not in FORMATS:
        raise ExoError(f"format: must be c, onnx or all (got {fmt!r})", argument="format")
    if with_server and fmt not in ("c", "all"):
        raise ExoError("with-server: the server is C; use --format c or all",
                       argument="with-server")


def run(cfg: ExoConfig, *, model: Path, precision: str = "float32", verify: bool = False,
        results: Path | None = None, root: Path | None = None, out: Path | None = None,
        force: bool = False, fmt: str = "c", with_server: bool = False) -> tuple[Path, dict]:
    """Export the model's controller (into ``out``, or the store); with ``verify``, replay
    ``results`` (evaluate's results.h5) through the compiled export and time it; with
    ``with_server``, also ``exo_server.c`` (:mod:`exo.export.server_c`, the C ``main`` of
    ``exo serve``)."""
    check_options(precision, fmt, with_server)
    want_c, want_onnx = fmt in ("c", "all"), fmt in ("onnx", "all")
    model = Path(model)
    policy, meta = load_policy(model, cfg)
    mh = model_hash(model)
    key = export_key(cfg, mh, precision, fmt)
    if with_server:  # the server's own inputs: its text's format and the guard it compiles in
        key = EXPORT.key(cfg, model=mh, lever_arm=list(cfg.straps.lever_arm), precision=precision,
                         format=fmt, server=[SERVER_FORMAT, cfg.guard.model_dump(mode="json")])
    with EXPORT.open(key, root, folder=Path(out) if out is not None else None) as stage:
        if verify and want_c and find_compiler() is None:
            raise ExoError("verify: no C compiler found (set CC or install gcc)", argument="verify")
        if verify and (results is None or not Path(results).is_file()):
            raise ExoError(f"verify: no evaluate results at {results}", argument="verify",
                           hint=Hint("evaluate"))
        cached = stage.cached(force)
        if cached is not None and (not verify or "verify" in cached):
            return stage.folder, cached
        if want_onnx:
            try:
                import onnx  # noqa: F401  (optional: the [export] extra; checked before any work)
            except ImportError:
                raise ExoError("format: onnx needs the onnx package: pip install 'exo[export]'",
                               argument="format") from None
        stage.begin()
        warned = [w for w in [plant_warning(model, cfg)] if w]  # in the header and manifest
        header, source, example = render(policy, meta, cfg, mh, precision, warned)

        def build(tmp: Path) -> dict:
            own = {"precision": precision, "format": fmt, "model_hash": mh,
                   "input_set": meta["input_set"], "inputs": meta["inputs"], **sizes(policy, precision),
                   **({"warnings": warned} if warned else {})}
            if want_c:
                (tmp / "exo_hybrid.h").write_text(header)
                (tmp / "exo_hybrid.c").write_text(source)
                (tmp / "example.c").write_text(example)
            if with_server:
                (tmp / "exo_server.c").write_text(render_server(policy, meta, cfg, mh, precision))
                own["server"] = SERVER_FORMAT
            if want_onnx:
                own.update(export_onnx(tmp, policy, meta, cfg, precision))
            if verify:
                own["verify"] = {}
                if want_c:
                    own["verify"]["replay"] = replay(tmp, Path(results), precision, meta["input_set"],
                                                       cfg.hybrid.rate_limit)
                    own["verify"]["hybrid_step_ns"] = time_step(tmp)
                if want_onnx:
                    own["verify"]["onnx"] = replay_onnx(tmp, Path(results), policy, meta, cfg, precision)
            return own

        return stage.folder, stage.publish(build, cfg=cfg, upstream={"model": mh})


