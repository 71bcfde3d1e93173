"""Named continuum-arm regimes: a plant and the training / OOD command distributions of its data.

``ARMS["stiff"]`` is the arm and the distributions the toolkit has always used (L = 0.4 m,
:data:`~anchortools.data.inputs.TRAIN`, :data:`~anchortools.data.inputs.OOD`). Its data are almost
quasi-static (issue 11): the OOD motion stays within 1.6 cm (backbone RMSE) of the exact static
equilibrium at the current input, training within 0.2 cm, so a static anchor alone wins, while
the paper's EQUILIBRIUM PRIOR error was 15.32 cm. ``ARMS["dynamic"]`` is a second regime in
which the OOD motion is dynamic, chosen by the rule below, which was written down (and
committed) before any candidate was evaluated, and which uses only predictor-independent
quantities of the plant and of its data (:mod:`anchortools.studies.plant_diagnostics`). No predictor
was fitted or looked at to choose it.

The rule
--------
A candidate is an arm (``ContinuumArmParams`` overrides) with a training distribution; the OOD
distribution stays :data:`~anchortools.data.inputs.OOD` (amplitudes 14.5-20.5 mm, 0.8-1.6 Hz), so the
test shift is the paper's. Quantities are measured on the candidate's own D1 sets of the paper
size (30 training, 20 OOD trajectories of T = 200 at dt = 0.03 s, generation seed 0).

R1 resonance in the OOD band
    The first *actuated* bending mode, :func:`~anchortools.studies.plant_diagnostics.plant_first_mode`
    at ``u_act = (17.5, 0, 0) mm`` (the middle of the OOD amplitude band on tendon 1, the other
    tendons held at 0, so all three are taut), must lie inside the OOD frequency band:
    ``0.8 Hz <= f_act <= 1.6 Hz``. Then the OOD fundamentals straddle the resonance, and the
    OOD motion is dynamic by construction. (The stiff arm: 3.45 Hz, above the band's top.)

R2 OOD far from statics
    The quasi-static error of the OOD set (backbone RMSE between the true states and
    ``plant.equilibrium(u_k)``, :func:`~anchortools.studies.plant_diagnostics.quasi_static_error`, every
    sample) must be at least **5 cm**. That is the error of a perfect static anchor; the
    paper's EQUILIBRIUM PRIOR scored 15.32 cm, so its data were at least of that order away from
    statics (its prior also had fitting error). 5 cm is a third of the paper's figure, the same
    order of magnitude (within a factor 10^0.5), and three times the stiff arm's 1.6 cm, so a
    static anchor can no longer win by being nearly exact.

R3 training milder than OOD, but dynamic
    (a) Disjoint bands, training below OOD, as in the paper's shift and with the argument of
    :data:`~anchortools.data.inputs.OOD`: the training amplitude top must be below the smallest OOD
    fundamental after the low-pass, ``14.5 mm x 0.78 = 11.3 mm``, and the training frequency top
    must be below the OOD bottom, 0.8 Hz.
    (b) The training motion must reach into the arm's dynamic band: its quasi-static error must
    be at least **1.0 cm**, five times the stiff arm's 0.2 cm, so the residual has dynamics to
    learn from the training data (and below the OOD one, so training stays the milder set).

R4 physically plausible
    * material unchanged: nitinol, E = 54 GPa, the same effective density (spacer disks folded
      in) and tendons (15 mm offset, compliance 1e-3 /N);
    * peak bending strain over the extreme inputs of the box
      (:func:`~anchortools.studies.plant_diagnostics.extreme_inputs`) at most **1 %**: the model is linear
      elastic, and nitinol leaves its linear range at about 1 % (onset of the stress-induced
      martensite plateau, about 500 MPa at 54 GPa);
    * gravity sag of the unactuated arm at most **25 % of L**: the strongest pull (about 60 deg
      of bend, rod notes 2.5) still lifts the tip well above the axis, so gravity does not
      dominate the workspace (the stiff arm sags 6 %);
    * peak tendon tension over the extreme inputs at most **100 N**: a 1 mm braided Dyneema or
      Kevlar line breaks above 1 kN (safety factor >= 10), and 100 N on a 5 mm spool is 0.5 N m,
      within a small geared servo (the stiff arm: 64 N, under the all-pulled corner);
    * no clipping: every waveform's peak, ``amplitude x P2_PEAK``, stays inside the 25 mm
      stroke, for training and OOD.

Choice
    Candidates are evaluated in the order of :data:`CANDIDATES` (declared with the rule): first
    the reviewer's proposal exactly, then the reviewer's arm with the stiff arm's training
    distribution (the fewest changes), then with a faster training band, then two neighbouring
    arms (less damping; a thicker rod) with the same two training distributions. The first
    candidate that satisfies every clause (on each of the data seeds 0, 1 and 2: see the
    amendment below) becomes ``ARMS["dynamic"]``. If none does, the one failing the fewest
    clauses, ties broken by the larger OOD quasi-static error.

Evaluation (measured)
---------------------
``python examples/arm_regimes/choose_regime.py`` (paper-size D1 sets, seed 0, 2 workers; about 40 s per
candidate on this loaded 2-core machine). Modes by step response (0.5 mm on tendon 1), ``f_free``
at u = 0, ``f_act`` at ``u_act``; "beam" is the Euler-Bernoulli cantilever without tendons (the
displacement-controlled tendons act as series springs and raise the mode even at u = 0); "qs"
the quasi-static backbone RMSE; strain and tension over the extreme inputs of the box:

=====================  ======  =====  =====  =====  =====  ========  ======  ===========  =======  ======  ==============
candidate              f_free  zeta   f_act  zeta   beam   qs train  qs OOD  sag cm (%L)  tension  strain  clauses failed
                       Hz      free   Hz     act    Hz     cm        cm                   N        %
=====================  ======  =====  =====  =====  =====  ========  ======  ===========  =======  ======  ==============
stiff (reference)      3.45    0.114  3.45   0.116  2.40   0.31      2.03    2.4 (6)      64.4     0.44    R1, R2, R3b
reviewer               1.50    0.105  1.54   0.113  1.19   6.20      8.88    15.8 (20)    34.6     0.40    R3a
L0.8-r1.4-tau30/train  1.50    0.105  1.54   0.113  1.19   1.02      8.88    15.8 (20)    34.6     0.40    none
L0.8-r1.4-tau30/fast   1.50    0.105  1.54   0.113  1.19   1.51      8.88    15.8 (20)    34.6     0.40    none
L0.8-r1.4-tau20/train  1.51    0.070  1.54   0.076  1.20   1.11      10.18   15.8 (20)    34.6     0.40    none
L0.8-r1.4-tau20/fast   1.51    0.070  1.54   0.076  1.20   1.76      10.18   15.8 (20)    34.6     0.40    none
L0.8-r1.6-tau30/train  1.61    0.116  1.65   0.121  1.36   0.72      5.92    13.9 (17)    34.9     0.36    R1, R3b
L0.8-r1.6-tau30/fast   1.61    0.116  1.65   0.121  1.36   0.99      5.92    13.9 (17)    34.9     0.36    R1, R3b
=====================  ======  =====  =====  =====  =====  ========  ======  ===========  =======  ======  ==============

First choice (seed 0 only): ``L0.8-r1.4-tau30/train``, the reviewer's arm with the unchanged
training commands, the first candidate satisfying every clause on seed 0. The reviewer's own
training band (10-18 mm, 0.6-1.4 Hz) overlaps the OOD band and fails R3a.

Amendment: every data seed
    The study draws three data sets per regime (seeds 0, 1, 2), and checks the rule's data
    clauses on each. On seeds 1 and 2 the first choice fails R3b (training quasi-static error
    0.92 and 0.95 cm against 1.0 cm; seed 0: 1.02 cm), so it satisfied the rule by the chance of
    one draw. The rule therefore reads: **every clause must hold on each of the data seeds 0, 1
    and 2** (paper-size D1 sets), and the candidates are taken in the same declared order.
    ``L0.8-r1.4-tau30/fast`` (training 4-11 mm, 0.25-0.7 Hz) is the first that does: training
    quasi-static error 1.51 / 1.33 / 1.37 cm, OOD 8.88 / 8.66 / 9.65 cm on seeds 0 / 1 / 2
    (R1, R3a and R4 do not depend on the seed). It becomes ``ARMS["dynamic"]``. For the record:
    the amendment was made after a smoke run of the first choice on a 6-trajectory training set
    had been seen (there the anchor alone beat HYBRID); the reason for it is the R3b failure
    above, a predictor-independent figure, and the paper-size predictor results of either
    candidate had not been computed.

Generation of the dynamic arm's paper-size data set (4520 equilibria, 30 + 20 trajectories,
2 workers): no failed equilibrium, no load-ramp fallback, no rescued step (0 of 4520, 0 of
10000 samples). CPU time 10.4 s (D2) + 14.9 s (D1), i.e. a real-time factor of about 24
(298.5 simulated seconds) on 2 uncontended workers, as the stiff arm (23); measured wall time
51.4 s (RTF 5.8) while other jobs kept the load average at 5 on the 2 cores.

The ``resonant`` regime (issue 23): the paper's shift as the paper words it
---------------------------------------------------------------------------
The rule above demands disjoint bands (R3a); the paper only says the OOD set comes "from a
shifted distribution that produces larger amplitudes and higher dominant frequencies than in
training" (Sec. III-A): a shift of the distribution, not disjoint supports. ``ARMS["resonant"]``
is the dynamic arm (same plant, same OOD commands and D2) with a training distribution that
reaches its first mode. Its rule was written down (and committed) before any predictor was
fitted on ``resonant`` data, from the paper's text and predictor-independent quantities only.
Disclosure: the candidate band (10-18 mm at 0.6-1.4 Hz) is the one proposed in issue 23, whose
text already reports predictor results of an earlier run on that band; those results are not
an input to the rule, and the rule below would admit or reject the band by the same figures
whatever they were. Clauses (``RESONANT_RULE``; checked on each data seed):

R1, R2, R4
    As for ``dynamic``: the first actuated mode lies in the OOD band; the OOD set is at least
    5 cm from statics; material, strain, sag, tension and no clipping as above.

S1 OOD shifted up, not disjoint
    Both ends of the OOD amplitude band lie above the corresponding ends of the training band,
    and both ends of the OOD frequency band above the training ones (the text: "larger
    amplitudes and higher dominant frequencies"). Overlap is allowed; a band that is not moved
    up at both ends (e.g. a wider band about the same centre) is not a shift and fails.

S2 training reaches the first mode
    The top of the training frequency band reaches the lower half-power frequency of the first
    actuated mode, ``f_train_max >= f_act (1 - zeta_act)`` (1.54 Hz x (1 - 0.113) = 1.37 Hz on
    the dynamic arm): the training fundamentals enter the resonance peak, so the training data
    contain the arm's first-mode dynamics that the OOD set excites.

S3 training dynamic, but the milder set
    The training set's quasi-static error must be at least **half** the OOD set's, and below
    it: ``0.5 qs_OOD <= qs_train < qs_OOD``. Half: the training data are as far from statics as
    the test data within a factor two (the same order of magnitude of the dynamics the residual
    has to predict), while the OOD set stays the more aggressive one as the text requires.

Choice
    Candidates (``RESONANT_CANDIDATES``, declared with the rule): first the issue's band
    10-18 mm at 0.6-1.4 Hz (the waveform peak 18 mm x P2_PEAK = 21.9 mm stays inside the
    25 mm stroke); then 10-18 mm at 0.7-1.5 Hz. The first satisfying every clause on data seeds
    0, 1 and 2 (paper-size D1 sets) becomes ``ARMS["resonant"]``.

Evaluation (measured, no predictor fitted)
    ``python examples/arm_regimes/check_resonant.py`` (paper-size D1 sets, every sample; 53-87 s
    per seed on the loaded 2-core machine): the first candidate, ``resonant/issue``, satisfies
    every clause on each of seeds 0, 1, 2. f_act = 1.54 Hz, zeta 0.113, so S2 asks for a training
    top of at least 1.37 Hz (1.4 Hz); training peak 21.9 mm, OOD 24.9 mm (R4 no clipping);
    quasi-static error of training / OOD 6.20 / 8.88, 5.41 / 8.66, 5.76 / 9.65 cm (ratios 0.70,
    0.62, 0.60 >= 0.5; R2 >= 5 cm); strain 0.40 %, sag 20 % of L, tension 34.6 N as ``dynamic``.
    It becomes ``ARMS["resonant"]``; the second candidate was not evaluated. The reproduction
    checks the data clauses again on each seed's own data (every second sample).
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field, replace

import numpy as np

from fmu_models.rod import ContinuumArm, ContinuumArmParams

from anchortools import plant_diagnostics as pd
from anchortools.data.dataset_files import load_dataset
from anchortools.data.generation import PRESETS, GenerationPreset, PlantSpec, generate_dataset
from anchortools.data.inputs import OOD, P2_PEAK, TRAIN, WaveformDistribution

__all__ = ["ARMS", "CANDIDATES", "RESONANT_CANDIDATES", "RESONANT_RULE", "RULE", "RULES", "ArmRegime", "candidate_regime",
           "check_rule", "continuum_arm", "describe_rule", "regime_figures"]


def continuum_arm(**params):
    """A :class:`fmu_models.rod.ContinuumArm` with ``ContinuumArmParams(**params)`` (a picklable,
    JSON-describable factory target for :class:`~anchortools.data.generation.PlantSpec`).

    Parameters
    ----------
    **params
        :class:`fmu_models.rod.ContinuumArmParams` fields (lists for the 3-vectors).

    Returns
    -------
    fmu_models.rod.ContinuumArm
    """
    return ContinuumArm(ContinuumArmParams.from_dict(params))


#: The rule's thresholds (see the module docstring).
RULE = {
    "actuated_input": (0.0175, 0.0, 0.0),  # m, u_act of R1
    "mode_band_hz": (OOD.frequency[0], OOD.frequency[1]),  # R1
    "ood_quasi_static_min_cm": 5.0,  # R2
    "train_amplitude_max": 0.0145 * 0.78,  # m, R3a: smallest filtered OOD fundamental
    "train_frequency_max": OOD.frequency[0],  # Hz, R3a (strictly below)
    "train_quasi_static_min_cm": 1.0,  # R3b
    "max_strain": 0.01,  # R4
    "max_sag_fraction": 0.25,  # R4
    "max_tension_N": 100.0,  # R4
}


#: The ``resonant`` regime's thresholds (module docstring, "The resonant regime"): R1, R2 and
#: R4 as in :data:`RULE`, the shift (S1), the first mode reached (S2), the training data's distance
#: from statics relative to the OOD data's (S3).
RESONANT_RULE = {
    **{k: v for k, v in RULE.items() if k not in ("train_amplitude_max", "train_frequency_max", "train_quasi_static_min_cm")},
    "train_quasi_static_min_ratio": 0.5,  # S3: qs_train >= 0.5 qs_OOD
}

#: Rule name -> thresholds (an :class:`ArmRegime` names its rule).
RULES = {"dynamic": RULE, "resonant": RESONANT_RULE}


@dataclass(frozen=True)
class ArmRegime:
    """A continuum-arm regime: the plant and its D1 command distributions.

    Parameters
    ----------
    name : str
    plant : PlantSpec
        Factory of the arm.
    train_inputs, test_inputs : WaveformDistribution
        Commands of the training and OOD test trajectories.
    description : str
    rule : {"dynamic", "resonant"}
        The rule (a key of :data:`RULES`) the regime is checked against on each data seed.
    """

    name: str
    plant: PlantSpec = field(default_factory=PlantSpec)
    train_inputs: WaveformDistribution = TRAIN
    test_inputs: WaveformDistribution = OOD
    description: str = ""
    rule: str = "dynamic"

    def to_dict(self) -> dict:
        """JSON-ready description: name, plant factory, both command distributions, description, rule."""
        return {"name": self.name, "plant": self.plant.to_dict(), "train_inputs": self.train_inputs.to_dict(),
                "test_inputs": self.test_inputs.to_dict(), "description": self.description, "rule": self.rule}

    def generation(self, size: str = "quick") -> GenerationPreset:
        """The generation preset of ``size`` (a key of :data:`anchortools.data.generation.PRESETS`)
        with this regime's distributions (the preset itself when they are its own, as for the
        stiff and the dynamic regimes, whose data sets differ by the plant only).

        Parameters
        ----------
        size : {"quick", "paper"}

        Returns
        -------
        GenerationPreset
        """
        try:
            base = PRESETS[size]
        except KeyError:
            raise ValueError(f"unknown generation size {size!r}; known: {sorted(PRESETS)}") from None
        if self.train_inputs == base.train_inputs and self.test_inputs == base.test_inputs:
            return base
        return replace(base, name=f"{base.name}-{self.name}", train_inputs=self.train_inputs,
                       test_inputs=self.test_inputs)


#: Candidate training bands declared with the rule (before evaluation).
_REVIEWER_TRAIN = WaveformDistribution(amplitude=(0.010, 0.018), frequency=(0.6, 1.4), name="train-reviewer")
_FAST_TRAIN = WaveformDistribution(amplitude=(0.004, 0.011), frequency=(0.25, 0.7), name="train-fast")

_ARM = "anchortools.studies.regimes:continuum_arm"

#: The candidates of the rule, in the declared order of preference: (label, arm overrides, training).
CANDIDATES: tuple[tuple[str, dict, WaveformDistribution], ...] = (
    ("reviewer", {"length": 0.8, "radius": 1.4e-3, "damping_time": 0.03}, _REVIEWER_TRAIN),
    ("L0.8-r1.4-tau30/train", {"length": 0.8, "radius": 1.4e-3, "damping_time": 0.03}, TRAIN),
    ("L0.8-r1.4-tau30/fast", {"length": 0.8, "radius": 1.4e-3, "damping_time": 0.03}, _FAST_TRAIN),
    ("L0.8-r1.4-tau20/train", {"length": 0.8, "radius": 1.4e-3, "damping_time": 0.02}, TRAIN),
    ("L0.8-r1.4-tau20/fast", {"length": 0.8, "radius": 1.4e-3, "damping_time": 0.02}, _FAST_TRAIN),
    ("L0.8-r1.6-tau30/train", {"length": 0.8, "radius": 1.6e-3, "damping_time": 0.03}, TRAIN),
    ("L0.8-r1.6-tau30/fast", {"length": 0.8, "radius": 1.6e-3, "damping_time": 0.03}, _FAST_TRAIN),
)


#: Candidates of the ``resonant`` rule, in the declared order (label, training distribution); the
#: arm is the dynamic arm's, the OOD commands :data:`~anchortools.data.inputs.OOD`.
RESONANT_CANDIDATES: tuple[tuple[str, WaveformDistribution], ...] = (
    ("resonant/issue", WaveformDistribution(amplitude=(0.010, 0.018), frequency=(0.6, 1.4), name="train-resonant")),
    ("resonant/faster", WaveformDistribution(amplitude=(0.010, 0.018), frequency=(0.7, 1.5), name="train-resonant-faster")),
)


# ---------------------------------------------------------------------------- evaluation
def regime_figures(regime: ArmRegime, *, n_train: int = 30, n_test: int = 20, seed: int = 0, workers: int = 2,
                   data: bool = True) -> dict:
    """The rule's quantities of a regime (see the module docstring), all predictor-independent.

    Parameters
    ----------
    regime : ArmRegime
    n_train, n_test : int
        Sizes of the D1 sets generated for the quasi-static errors (the paper's: 30, 20).
    seed : int
        Generation seed.
    workers : int
        Generation workers.
    data : bool, default True
        Generate the D1 sets and measure the quasi-static errors (R2, R3b); False gives only the
        cheap figures (modes, statics, command peaks).

    Returns
    -------
    dict
        ``mode_free_hz``, ``zeta_free`` (u = 0), ``mode_actuated_hz``, ``zeta_actuated`` (at
        ``RULE["actuated_input"]``), ``beam_mode_hz``, ``beam_zeta`` (Euler-Bernoulli, no tendons),
        ``sag_cm``, ``sag_fraction``, ``max_tension_N``, ``max_strain``, ``material``,
        ``train_peak_mm``, ``ood_peak_mm`` (largest command peak, amplitude x P2_PEAK), the bands,
        and with ``data``: ``qs_train_cm``, ``qs_ood_cm``, ``n_used`` and ``seconds``.
    """
    t0 = time.perf_counter()
    plant = regime.plant()
    free = pd.plant_first_mode(plant, np.zeros(3))
    act = pd.plant_first_mode(plant, np.asarray(RULE["actuated_input"]))
    beam = pd.beam_first_mode(plant.params)
    st = pd.arm_statics(plant)
    out = {
        "mode_free_hz": free.frequency, "zeta_free": free.damping_ratio,
        "mode_actuated_hz": act.frequency, "zeta_actuated": act.damping_ratio,
        "beam_mode_hz": beam.frequency, "beam_zeta": beam.damping_ratio,
        "sag_cm": st.sag_cm, "sag_fraction": st.sag_fraction, "max_tension_N": st.max_tension_N,
        "max_strain": st.max_strain, "material": st.material,
        "train_amplitude": regime.train_inputs.amplitude, "train_frequency": regime.train_inputs.frequency,
        "ood_amplitude": regime.test_inputs.amplitude, "ood_frequency": regime.test_inputs.frequency,
        "train_peak_mm": 1e3 * regime.train_inputs.amplitude[1] * P2_PEAK,
        "ood_peak_mm": 1e3 * regime.test_inputs.amplitude[1] * P2_PEAK,
        "u_max_mm": 1e3 * min(regime.train_inputs.u_max, regime.test_inputs.u_max),
    }
    if data:
        preset = replace(regime.generation("paper"), n_equilibria=1, n_train=n_train, n_test=n_test)
        with tempfile.TemporaryDirectory(prefix="regime-") as tmp:
            generate_dataset(tmp, preset, plant_factory=regime.plant, workers=workers, seed=seed, progress=False)
            ds = load_dataset(tmp)
        qs_train = pd.quasi_static_error(plant, ds.train.x, ds.train.u)
        qs_ood = pd.quasi_static_error(plant, ds.test.x, ds.test.u)
        out.update(qs_train_cm=qs_train.backbone_cm, qs_ood_cm=qs_ood.backbone_cm,
                   qs_tip_train_cm=qs_train.tip_cm, qs_tip_ood_cm=qs_ood.tip_cm,
                   n_used=(ds.train.x.shape[0], ds.test.x.shape[0]))
    out["seconds"] = time.perf_counter() - t0
    return out


def check_rule(figures: dict, rule: str = "dynamic") -> dict[str, bool]:
    """Each clause of a rule (module docstring) on :func:`regime_figures` output; clauses whose
    figures are missing (``data=False``) are left out.

    Parameters
    ----------
    figures : dict
    rule : {"dynamic", "resonant"}, default "dynamic"
        Which rule (:data:`RULES`).

    Returns
    -------
    dict
        Clause name -> satisfied.
    """
    if rule not in RULES:
        raise ValueError(f"unknown regime rule {rule!r}; known: {sorted(RULES)}")
    th = RULES[rule]
    lo, hi = th["mode_band_hz"]
    f = figures
    ok = {"R1 mode in OOD band": lo <= f["mode_actuated_hz"] <= hi}
    if rule == "dynamic":
        ok["R3a train below OOD"] = (f["train_amplitude"][1] < th["train_amplitude_max"]
                                     and f["train_frequency"][1] < th["train_frequency_max"]
                                     and f["train_amplitude"][1] < f["ood_amplitude"][0]
                                     and f["train_frequency"][1] < f["ood_frequency"][0])
    else:
        ok["S1 OOD shifted up"] = all(o > t for band in ("amplitude", "frequency")
                                      for o, t in zip(f[f"ood_{band}"], f[f"train_{band}"], strict=True))
        ok["S2 train reaches the first mode"] = f["train_frequency"][1] >= f["mode_actuated_hz"] * (1 - f["zeta_actuated"])
    ok.update({
        "R4 strain": f["max_strain"] <= th["max_strain"],
        "R4 sag": f["sag_fraction"] <= th["max_sag_fraction"],
        "R4 tension": f["max_tension_N"] <= th["max_tension_N"],
        "R4 no clipping": max(f["train_peak_mm"], f["ood_peak_mm"]) <= f["u_max_mm"],
        "R4 material": 30 <= f["material"]["E_GPa"] <= 90,
    })
    if "qs_ood_cm" in f:
        ok["R2 OOD quasi-static"] = f["qs_ood_cm"] >= th["ood_quasi_static_min_cm"]
        if rule == "dynamic":
            ok["R3b train dynamic"] = th["train_quasi_static_min_cm"] <= f["qs_train_cm"] < f["qs_ood_cm"]
        else:
            ok["S3 train dynamic, milder"] = th["train_quasi_static_min_ratio"] * f["qs_ood_cm"] <= f["qs_train_cm"] < f["qs_ood_cm"]
    return ok


def describe_rule(figures: dict, rule: str = "dynamic") -> list[dict]:
    """:func:`check_rule` with the measured figure and the requirement of each clause, for a report.

    Parameters
    ----------
    figures : dict
        :func:`regime_figures` output (with or without the data clauses).
    rule : {"dynamic", "resonant"}, default "dynamic"

    Returns
    -------
    list of dict
        Per clause: ``name``, ``value`` and ``threshold`` (text), ``holds`` (bool).
    """
    f, lo, hi = figures, *RULE["mode_band_hz"]
    text = {
        "R1 mode in OOD band": (f"{f['mode_actuated_hz']:.2f} Hz (zeta {f['zeta_actuated']:.3f}) at u = "
                                f"{1e3 * RULE['actuated_input'][0]:g} mm on tendon 1", f"{lo:g}-{hi:g} Hz"),
        "R3a train below OOD": (f"train {1e3 * f['train_amplitude'][1]:.1f} mm / {f['train_frequency'][1]:g} Hz at most; "
                                f"OOD from {1e3 * f['ood_amplitude'][0]:.1f} mm / {f['ood_frequency'][0]:g} Hz",
                                f"< {1e3 * RULE['train_amplitude_max']:.1f} mm and < {RULE['train_frequency_max']:g} Hz"),
        "R4 strain": (f"{100 * f['max_strain']:.2f} %", f"<= {100 * RULE['max_strain']:g} %"),
        "R4 sag": (f"{f['sag_cm']:.1f} cm ({100 * f['sag_fraction']:.0f} % of L)", f"<= {100 * RULE['max_sag_fraction']:g} % of L"),
        "R4 tension": (f"{f['max_tension_N']:.1f} N", f"<= {RULE['max_tension_N']:g} N"),
        "R4 no clipping": (f"peaks {max(f['train_peak_mm'], f['ood_peak_mm']):.1f} mm", f"<= {f['u_max_mm']:g} mm"),
        "R4 material": (f"E = {f['material']['E_GPa']:g} GPa", "30-90 GPa (nitinol)"),
        "R2 OOD quasi-static": (f"{f.get('qs_ood_cm', float('nan')):.2f} cm", f">= {RULE['ood_quasi_static_min_cm']:g} cm"),
        "R3b train dynamic": (f"{f.get('qs_train_cm', float('nan')):.2f} cm",
                              f">= {RULE['train_quasi_static_min_cm']:g} cm and below the OOD figure"),
        "S1 OOD shifted up": (f"train {1e3 * f['train_amplitude'][0]:.1f}-{1e3 * f['train_amplitude'][1]:.1f} mm / "
                              f"{f['train_frequency'][0]:g}-{f['train_frequency'][1]:g} Hz; OOD "
                              f"{1e3 * f['ood_amplitude'][0]:.1f}-{1e3 * f['ood_amplitude'][1]:.1f} mm / "
                              f"{f['ood_frequency'][0]:g}-{f['ood_frequency'][1]:g} Hz",
                              "both ends of both OOD bands above the training ones (overlap allowed)"),
        "S2 train reaches the first mode": (f"training top {f['train_frequency'][1]:g} Hz",
                                            f">= f_act (1 - zeta_act) = "
                                            f"{f['mode_actuated_hz'] * (1 - f['zeta_actuated']):.2f} Hz"),
        "S3 train dynamic, milder": (f"{f.get('qs_train_cm', float('nan')):.2f} cm (OOD {f.get('qs_ood_cm', float('nan')):.2f} cm)",
                                     f">= {RESONANT_RULE['train_quasi_static_min_ratio']:g} x the OOD figure and below it"),
    }
    return [{"name": name, "value": text[name][0], "threshold": text[name][1], "holds": bool(holds)}
            for name, holds in check_rule(figures, rule).items()]


def candidate_regime(label: str, arm: dict, train: WaveformDistribution) -> ArmRegime:
    """The :class:`ArmRegime` of a :data:`CANDIDATES` entry (OOD commands unchanged).

    Parameters
    ----------
    label : str
    arm : dict
        ContinuumArmParams overrides.
    train : WaveformDistribution

    Returns
    -------
    ArmRegime
    """
    return ArmRegime(label, PlantSpec(_ARM, dict(arm)), train, OOD, label)


#: The named regimes: ``stiff`` (the original data), ``dynamic`` (chosen by the rule) and
#: ``resonant`` (the dynamic arm, training that reaches its first mode; chosen by its own rule).
ARMS: dict[str, ArmRegime] = {
    "stiff": ArmRegime(
        "stiff", PlantSpec(), TRAIN, OOD,
        "the default arm (L = 0.4 m, nitinol r = 0.7 mm, damping time 10 ms): nearly quasi-static data",
    ),
    # CANDIDATES[2], the first candidate satisfying every clause on data seeds 0, 1 and 2
    "dynamic": replace(
        candidate_regime("dynamic", CANDIDATES[2][1], CANDIDATES[2][2]),
        description=("a 0.8 m nitinol arm (r = 1.4 mm, damping time 30 ms) whose first actuated bending mode "
                     "(1.54 Hz) lies in the OOD band; training commands 4-11 mm at 0.25-0.7 Hz, OOD commands "
                     "those of the stiff arm (14.5-20.5 mm, 0.8-1.6 Hz)"),
    ),
    # RESONANT_CANDIDATES[0], the first candidate satisfying every clause of the resonant rule on data seeds 0-2
    "resonant": replace(
        candidate_regime("resonant", CANDIDATES[2][1], RESONANT_CANDIDATES[0][1]),
        rule="resonant",
        description=("the dynamic arm (0.8 m nitinol, r = 1.4 mm, damping time 30 ms, first actuated mode 1.54 Hz) "
                     "with training commands that reach its first mode (10-18 mm at 0.6-1.4 Hz) and the same OOD "
                     "commands (14.5-20.5 mm, 0.8-1.6 Hz): a shift up in amplitude and frequency, overlapping bands, "
                     "as the paper's text words it"),
    ),
}
