"""Selection that serves rollouts: certified anchored predictors chosen by open-loop rollout validation.

The protocol (shared by the continuum study's certified stage and ``anchortools learn``):

1. the candidates (:class:`CertifiedGrid`: anchor, memory, training mode, ridge weight, beta)
   are fixed before any score is seen;
2. each is fitted on the *fit* part of the training trajectories and scored by its open-loop
   **rollout** RMSE on the *validation* part (normalised state units;
   :func:`~anchortools.analysis.selection.rollout_rmse`), and certified on that fit
   (:func:`certify`);
3. the chosen one is the best-scoring candidate whose certificate holds; it is refitted on all
   training trajectories and certified again (if the refit fails, the next one is taken).

Certificates (:func:`certify`): the Lyapunov contraction of the saturation-free affine map on
the (delay-embedded) state (:func:`~anchortools.analysis.lyapunov.lyapunov_certificate`); for a
memoryless predictor that it does not cover (state or residual saturation, nonlinear lifts),
Prop. 1's condition (11).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np

from anchortools.analysis.lyapunov import lyapunov_certificate
from anchortools.analysis.selection import rollout_rmse
from anchortools.analysis.study import memory_params
from anchortools.models.predictors import LATENT_PRESETS, PRESETS, make_predictor

__all__ = ["COMMON", "MEMORY_OPTIONS", "MIN_PROJECTION", "CertifiedGrid", "candidate_label", "certify",
           "choose_certified", "evaluate_candidate", "fit_candidate"]

#: The smallest factor a model with memory may be scaled by to become certified: the projection
#: removes spurious modes of a fit that is almost stable; a fit that needs more (an unstable
#: plant, say) is reported as not certified rather than replaced by a stable model of something else.
MIN_PROJECTION = 0.95

#: Settings every candidate shares: the paper's beta and input saturation, no state or residual
#: saturation (the Lyapunov certificate needs the map affine in the state).
COMMON = {"beta": 0.5, "clip_u": 8.0, "clip_x": None, "residual__clip": None}
#: Fixed anchor settings per preset (HYBRID's lambda_P); presets not listed have none.
ANCHOR = {"hybrid": {"anchor__alpha": 1e-3}}
#: What a candidate with memory adds to the same candidate without: its history and the
#: spectral-margin projection that keeps it certified.
MEMORY_OPTIONS = ("history", "enforce_stability")
#: Presets with a residual whose anchor is the linear-in-parameters EquilibriumPrior (its lift is
#: a grid axis).
LINEAR_ANCHOR = ("hybrid", "latent_hybrid")


@dataclass(frozen=True)
class CertifiedGrid:
    """The candidates of a certified anchored predictor.

    Parameters
    ----------
    presets : tuple of str
        Presets with a residual: ``"hybrid"`` (linear anchor), ``"neural_hybrid"``, ``"residual"``.
    multistep : tuple of (int, int or None)
        ``(multistep_iterations, multistep_horizon)`` pairs; ``(0, None)`` is one-step training.
    alphas : tuple of float
        Residual ridge weights.
    histories : tuple of int
        Past samples the residual sees (``history``; 0 is memoryless). A candidate with memory
        is fitted with ``enforce_stability=True``: its residual is scaled down, when needed,
        until the embedded map's spectral radius is at most 0.99, so that a refit on all the
        training data stays certified.
    betas : tuple of float
        Anchoring strengths (ignored by presets without an equilibrium anchor).
    time_constants : tuple of float
        Anchoring time constants in seconds (``anchor_time_constant``: ``beta = 1 - exp(-dt / tau)``
        at the data's sample period), candidates beside those of ``betas``; empty: none.
    anchor_lifts : tuple of str or dict
        Lifts of the linear equilibrium anchor (``anchor__lift`` of ``"hybrid"`` and
        ``"latent_hybrid"``: ``"identity"``, ``{"name": "hermite", "degree": 2}``, ...). A lift
        of the input leaves the map affine in the state, so the certificate is unchanged.
    latent_presets : tuple of str
        Presets of :class:`~anchortools.models.latent.LatentAnchoredPredictor`
        (:data:`~anchortools.models.predictors.LATENT_PRESETS`) fitted with each of ``latent``.
    latent : tuple of dict
        Settings of the latent-state candidates, e.g. ``({"order": 4}, {"order": 16,
        "block_rows": 8, "output_rank": 32})`` (empty: none); the input saturation is
        :data:`COMMON`'s, the pull and the linear anchor's lift each of the grid's.
    """

    presets: tuple = ("hybrid", "neural_hybrid")
    multistep: tuple = ((0, None), (4, 50), (8, 50))
    alphas: tuple = (10.0, 100.0)
    histories: tuple = (0, 2)
    betas: tuple = (0.5,)
    time_constants: tuple = ()
    anchor_lifts: tuple = ("identity",)
    latent_presets: tuple = ("latent_hybrid", "latent_neural_hybrid")
    latent: tuple = ()

    def __post_init__(self):
        for names, known, what in ((self.presets, PRESETS, "presets"), (self.latent_presets, LATENT_PRESETS,
                                                                         "latent_presets")):
            unknown = [n for n in names if n not in known]
            if unknown:
                raise ValueError(f"CertifiedGrid.{what}: unknown {unknown}; use some of {sorted(known)}")
        for settings in self.latent:
            if not isinstance(settings, dict) or not isinstance(settings.get("order"), int):
                raise ValueError(f"CertifiedGrid.latent: each entry is a dict with an int 'order', got {settings!r}")

    def _pulls(self, preset: str) -> list[dict]:
        """The anchoring settings of a preset: each beta, then each time constant, times each lift
        of a linear anchor (one entry for a preset without an equilibrium anchor)."""
        anchor = LATENT_PRESETS[preset] if preset in LATENT_PRESETS else PRESETS[preset][0]
        if anchor is None or not anchor.needs_equilibria:
            return [{}]
        pulls = [{} if b == COMMON["beta"] else {"beta": float(b)} for b in self.betas]
        pulls += [{"anchor_time_constant": float(tau)} for tau in self.time_constants]
        if preset not in LINEAR_ANCHOR:
            return pulls
        lifts = [{} if lift == "identity" else {"anchor__lift": lift} for lift in self.anchor_lifts]
        return [{**p, **lift} for p in pulls for lift in lifts]

    def candidates(self) -> list[tuple[str, dict]]:
        """(preset, parameters) of every candidate, in a fixed order: the anchored family, then
        the latent-state candidates."""
        out = []
        for preset, (iterations, horizon), alpha, history in itertools.product(
                self.presets, self.multistep, self.alphas, self.histories):
            for pull in self._pulls(preset):
                params = {**COMMON, **ANCHOR.get(preset, {}), "residual__alpha": float(alpha), **pull}
                if iterations:
                    params.update(multistep_iterations=int(iterations), multistep_horizon=int(horizon))
                if history:  # memory adds modes: project onto the certified set (spectral radius margin)
                    params.update(history=int(history), enforce_stability=True)  # MEMORY_OPTIONS
                out.append((preset, params))
        for preset, settings in itertools.product(self.latent_presets, self.latent):
            for pull in self._pulls(preset):
                out.append((preset, {"beta": COMMON["beta"], "clip_u": COMMON["clip_u"], **settings, **pull}))
        return out


def candidate_label(preset: str, params: dict) -> str:
    """A candidate's name: ``preset+option+...``, the options that differ from the preset's
    (e.g. ``hybrid+h3+a0.0001``, ``latent_hybrid+n16+rows8+rank32``, ``hybrid+a10+tau0.2s+hermite2``).

    Parameters
    ----------
    preset : str
    params : dict

    Returns
    -------
    str
    """
    extras = []
    if preset in LATENT_PRESETS:
        extras = [f"n{params['order']}"] + [f"{short}{params[key]}" for key, short in
                                             (("block_rows", "rows"), ("output_rank", "rank")) if params.get(key)]
    if params.get("history"):
        extras.append(f"h{params['history']}")
    if params.get("multistep_iterations"):
        extras.append(f"ms{params['multistep_iterations']}x{params['multistep_horizon']}")
    if "residual__alpha" in params and params.get("clip_x", 0) is None:
        extras.append(f"a{params['residual__alpha']:g}")
    if params.get("anchor_time_constant") is not None:
        extras.append(f"tau{params['anchor_time_constant']:.3g}s")
    elif params.get("beta", 0.5) != 0.5:
        extras.append(f"b{params['beta']:g}")
    lift = params.get("anchor__lift")
    if isinstance(lift, dict):
        extras.append(f"{lift['name']}{lift.get('degree', '')}")
    elif isinstance(lift, str) and lift != "identity":
        extras.append(lift)
    return "+".join([preset, *extras])


def certify(predictor) -> dict:
    """The predictor's stability certificate as a JSON-ready dict with ``holds`` and ``kind``.

    Parameters
    ----------
    predictor : AnchoredPredictor or LatentAnchoredPredictor
        Fitted.

    Returns
    -------
    dict
        ``kind`` ``"lyapunov"`` (:meth:`LyapunovCertificate.to_dict` figures), ``"prop1"``
        (condition (11) figures) or None (``refused`` says why: nothing covers it, or a model
        with memory had to be scaled below :data:`MIN_PROJECTION` to be stable).
    """
    shrink = float(getattr(predictor, "shrink_factor_", 1.0))
    memory = bool(getattr(predictor, "has_memory", False))  # a delay embedding or a latent state
    if memory and shrink < MIN_PROJECTION:
        return {"kind": None, "holds": False, "refused": f"the fit had to be scaled by {shrink:.3g} (below "
                f"{MIN_PROJECTION}) to be certified: the fit itself is not stable", "shrink_factor": shrink}
    try:
        lyapunov = lyapunov_certificate(predictor)
    except ValueError as refusal:
        if memory:
            return {"kind": None, "holds": False, "refused": str(refusal)}
        try:
            prop1 = predictor.certificate().to_dict()
        except ValueError as exc:
            return {"kind": None, "holds": False, "refused": f"{refusal}; {exc}"}
        return {"kind": "prop1", "holds": bool(prop1["condition_11_holds"]), **prop1}
    return {"kind": "lyapunov", "holds": bool(lyapunov.holds), **lyapunov.to_dict()}


def fit_candidate(preset: str, params: dict, train, equilibria, memory=None):
    """``make_predictor(preset, **params)`` fitted on ``train`` (and D2).

    Parameters
    ----------
    preset : str
    params : dict
    train : Trajectories
    equilibria : Equilibria or None
    memory : str or None
        Weight cache of neural anchors (:func:`~anchortools.analysis.study.memory_params`).

    Returns
    -------
    AnchoredPredictor
    """
    return make_predictor(preset, **params, **memory_params(preset, memory)).fit(train, equilibria)


def evaluate_candidate(preset: str, params: dict, fit, val, equilibria, memory=None) -> dict:
    """Fit on ``fit``, score the rollouts on ``val``, certify.

    Parameters
    ----------
    preset : str
    params : dict
    fit, val : Trajectories
        The fit and validation parts of the training trajectories.
    equilibria : Equilibria or None
    memory : str or None

    Returns
    -------
    dict
        ``preset``, ``params``, ``validation_rollout_rmse`` (None when not finite or refused),
        ``certified``, ``certificate``, ``seconds``.
    """
    t0 = time.perf_counter()
    try:
        p = fit_candidate(preset, params, fit, equilibria, memory)
        score, cert = rollout_rmse(p, val), certify(p)
    except (ValueError, np.linalg.LinAlgError) as exc:
        score, cert = float("inf"), {"kind": None, "holds": False, "refused": str(exc)}
    return {"preset": preset, "params": params, "validation_rollout_rmse": float(score) if np.isfinite(score) else None,
            "certified": bool(cert["holds"]), "certificate": cert, "seconds": time.perf_counter() - t0}


def choose_certified(rows: list, train, equilibria, memory=None, certified_only: bool = True):
    """The best candidate by validation rollout RMSE whose certificate holds, refitted on all of
    ``train`` and certified again (a candidate that fails after the refit is passed over).

    Parameters
    ----------
    rows : list of dict
        :func:`evaluate_candidate` rows.
    train : Trajectories
        All training trajectories.
    equilibria : Equilibria or None
    memory : str or None
    certified_only : bool, default=True
        False: among all candidates (the best overall, for a comparison).

    Returns
    -------
    chosen : dict or None
        The chosen row (None: no candidate qualifies).
    predictor : AnchoredPredictor or None
        Its refit.
    certificate : dict or None
        The refit's certificate.
    rejected : list of dict
        Candidates passed over because their refit was not certified.
    """
    eligible = sorted((r for r in rows if (r["certified"] or not certified_only)
                       and r["validation_rollout_rmse"] is not None), key=lambda r: r["validation_rollout_rmse"])
    rejected = []
    for r in eligible:
        final = fit_candidate(r["preset"], r["params"], train, equilibria, memory)
        cert = certify(final)
        if cert["holds"] or not certified_only:
            return r, final, cert, rejected
        rejected.append({"name": r.get("name"), "preset": r["preset"], "params": r["params"], "certificate": cert})
    return None, None, None, rejected
