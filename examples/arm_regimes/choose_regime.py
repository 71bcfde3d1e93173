"""Evaluate the stiff arm and the candidate arms of :mod:`anchortools.studies.regimes` by the rule written
in that module's docstring (predictor-independent figures only), print the table and the chosen
candidate. About 5-6 minutes on 2 cores.

    python examples/arm_regimes/choose_regime.py [--workers 2] [--json FILE]
"""

import argparse
import json

from anchortools.studies.regimes import ARMS, CANDIDATES, candidate_regime, check_rule, regime_figures


def _table(rows) -> str:
    head = ("| candidate | f_free Hz | zeta_free | f_act Hz | zeta_act | beam Hz | qs train cm | qs OOD cm | "
            "sag cm (% L) | max tension N | max strain % | clauses failed |")
    lines = [head, "|" + " --- |" * 12]
    for label, f, ok in rows:
        failed = ", ".join(k for k, v in ok.items() if not v) or "none"
        lines.append(f"| {label} | {f['mode_free_hz']:.2f} | {f['zeta_free']:.3f} | {f['mode_actuated_hz']:.2f} | "
                     f"{f['zeta_actuated']:.3f} | {f['beam_mode_hz']:.2f} | {f.get('qs_train_cm', float('nan')):.2f} | "
                     f"{f.get('qs_ood_cm', float('nan')):.2f} | {f['sag_cm']:.1f} ({100 * f['sag_fraction']:.0f}) | "
                     f"{f['max_tension_N']:.1f} | {100 * f['max_strain']:.2f} | {failed} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    rows = []
    ref = regime_figures(ARMS["stiff"], workers=args.workers)
    rows.append(("stiff (reference)", ref, check_rule(ref)))
    print(_table(rows), flush=True)
    for label, arm, train in CANDIDATES:
        f = regime_figures(candidate_regime(label, arm, train), workers=args.workers)
        rows.append((label, f, check_rule(f)))
        print(rows[-1][0], f"{f['seconds']:.1f} s", {k: v for k, v in rows[-1][2].items() if not v}, flush=True)
    print(_table(rows))
    cands = rows[1:]
    passing = [r for r in cands if all(r[2].values())]
    chosen = passing[0] if passing else min(cands, key=lambda r: (sum(not v for v in r[2].values()), -r[1]["qs_ood_cm"]))
    print(f"chosen: {chosen[0]} ({'satisfies every clause' if passing else 'fewest failed clauses'})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([{"candidate": r[0], "figures": r[1], "clauses": r[2]} for r in rows], fh, indent=1,
                      default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
