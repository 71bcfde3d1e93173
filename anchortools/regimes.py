"""Named continuum-arm regimes: a plant and the training / OOD command distributions of its data.

``ARMS["stiff"]`` is the arm and the distributions the toolkit has always used (L = 0.4 m,
:data:`~anchortools.inputs.TRAIN`, :data:`~anchortools.inputs.OOD`). Its data are almost
quasi-static (issue 11): the OOD motion stays within 1.6 cm (backbone RMSE) of the exact static
equilibrium at the current input, training within 0.2 cm, so a static anchor alone wins, while
the paper's EQUILIBRIUM PRIOR error was 15.32 cm. ``ARMS["dynamic"]`` is a second regime in
which the OOD motion is dynamic, chosen by the rule below, which was written down (and
committed) before any candidate was evaluated, and which uses only predictor-independent
quantities of the plant and of its data (:mod:`anchortools.plant_diagnostics`). No predictor
was fitted or looked at to choose it.

The rule
--------
A candidate is an arm (``ContinuumArmParams`` overrides) with a training distribution; the OOD
distribution stays :data:`~anchortools.inputs.OOD` (amplitudes 14.5-20.5 mm, 0.8-1.6 Hz), so the
test shift is the paper's. Quantities are measured on the candidate's own D1 sets of the paper
size (30 training, 20 OOD trajectories of T = 200 at dt = 0.03 s, generation seed 0).

R1 resonance in the OOD band
    The first *actuated* bending mode, :func:`~anchortools.plant_diagnostics.plant_first_mode`
    at ``u_act = (17.5, 0, 0) mm`` (the middle of the OOD amplitude band on tendon 1, the other
    tendons held at 0, so all three are taut), must lie inside the OOD frequency band:
    ``0.8 Hz <= f_act <= 1.6 Hz``. Then the OOD fundamentals straddle the resonance, and the
    OOD motion is dynamic by construction. (The stiff arm: 3.45 Hz, above the band's top.)

R2 OOD far from statics
    The quasi-static error of the OOD set (backbone RMSE between the true states and
    ``plant.equilibrium(u_k)``, :func:`~anchortools.plant_diagnostics.quasi_static_error`, every
    sample) must be at least **5 cm**. That is the error of a perfect static anchor; the
    paper's EQUILIBRIUM PRIOR scored 15.32 cm, so its data were at least of that order away from
    statics (its prior also had fitting error). 5 cm is a third of the paper's figure, the same
    order of magnitude (within a factor 10^0.5), and three times the stiff arm's 1.6 cm, so a
    static anchor can no longer win by being nearly exact.

R3 training milder than OOD, but dynamic
    (a) Disjoint bands, training below OOD, as in the paper's shift and with the argument of
    :data:`~anchortools.inputs.OOD`: the training amplitude top must be below the smallest OOD
    fundamental after the low-pass, ``14.5 mm x 0.78 = 11.3 mm``, and the training frequency top
    must be below the OOD bottom, 0.8 Hz.
    (b) The training motion must reach into the arm's dynamic band: its quasi-static error must
    be at least **1.0 cm**, five times the stiff arm's 0.2 cm, so the residual has dynamics to
    learn from the training data (and below the OOD one, so training stays the milder set).

R4 physically plausible
    * material unchanged: nitinol, E = 54 GPa, the same effective density (spacer disks folded
      in) and tendons (15 mm offset, compliance 1e-3 /N);
    * peak bending strain over the extreme inputs of the box
      (:func:`~anchortools.plant_diagnostics.extreme_inputs`) at most **1 %**: the model is linear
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
    candidate that satisfies every clause becomes ``ARMS["dynamic"]``. If none does, the one
    failing the fewest clauses, ties broken by the larger OOD quasi-static error.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from .generation import PRESETS, GenerationPreset, PlantSpec
from .inputs import OOD, TRAIN, WaveformDistribution

__all__ = ["ArmRegime", "ARMS", "CANDIDATES", "RULE", "continuum_arm"]


def continuum_arm(**params):
    """A :class:`fmu_models.rod.ContinuumArm` with ``ContinuumArmParams(**params)`` (a picklable,
    JSON-describable factory target for :class:`~anchortools.generation.PlantSpec`).

    Parameters
    ----------
    **params
        :class:`fmu_models.rod.ContinuumArmParams` fields (lists for the 3-vectors).

    Returns
    -------
    fmu_models.rod.ContinuumArm
    """
    from fmu_models.rod import ContinuumArm, ContinuumArmParams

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
    """

    name: str
    plant: PlantSpec = field(default_factory=PlantSpec)
    train_inputs: WaveformDistribution = TRAIN
    test_inputs: WaveformDistribution = OOD
    description: str = ""

    def generation(self, size: str = "quick") -> GenerationPreset:
        """The generation preset of ``size`` (a key of :data:`anchortools.generation.PRESETS`)
        with this regime's distributions; the stiff regime's presets are those presets unchanged.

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

_ARM = "anchortools.regimes:continuum_arm"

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

ARMS: dict[str, ArmRegime] = {
    "stiff": ArmRegime(
        "stiff", PlantSpec(), TRAIN, OOD,
        "the default arm (L = 0.4 m, nitinol r = 0.7 mm, damping time 10 ms): nearly quasi-static data",
    ),
}
