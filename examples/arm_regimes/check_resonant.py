"""The ``resonant`` regime's rule (anchortools.studies.regimes, "The resonant regime") on its
declared candidates and data seeds 0-2: predictor-independent figures only (no predictor is fitted).

    python examples/arm_regimes/check_resonant.py [--seeds 0,1,2]
"""

import argparse

from anchortools.studies.regimes import ARMS, RESONANT_CANDIDATES, check_rule, regime_figures
from dataclasses import replace


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]

    for label, train in RESONANT_CANDIDATES:
        regime = replace(ARMS["resonant"], name=label, train_inputs=train)
        cheap = regime_figures(regime, data=False)
        print(f"{label}: f_act {cheap['mode_actuated_hz']:.3f} Hz, zeta {cheap['zeta_actuated']:.3f}, "
              f"half-power {cheap['mode_actuated_hz'] * (1 - cheap['zeta_actuated']):.3f} Hz, strain {100 * cheap['max_strain']:.2f} %, "
              f"sag {100 * cheap['sag_fraction']:.0f} % L, tension {cheap['max_tension_N']:.1f} N, peaks {cheap['train_peak_mm']:.1f} / "
              f"{cheap['ood_peak_mm']:.1f} mm", flush=True)
        all_ok = True
        for seed in seeds:
            f = regime_figures(regime, seed=seed, workers=args.workers)
            ok = check_rule(f, "resonant")
            failed = [k for k, v in ok.items() if not v]
            all_ok &= not failed
            print(f"  seed {seed}: qs train {f['qs_train_cm']:.2f} cm, qs OOD {f['qs_ood_cm']:.2f} cm, "
                  f"ratio {f['qs_train_cm'] / f['qs_ood_cm']:.2f}; failed: {failed or 'none'} ({f['seconds']:.0f} s)", flush=True)
        if all_ok:
            print(f"first candidate satisfying every clause on seeds {seeds}: {label}")
            break


if __name__ == "__main__":
    main()
