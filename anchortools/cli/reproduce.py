"""``anchortools reproduce STUDY``: regenerate a study of the paper, with its report."""

from __future__ import annotations

import importlib

#: Study name -> module of :mod:`anchortools.reproduction` implementing it.
STUDIES = {
    "continuum": "continuum",
    "benchmarks": "benchmarks",
}


def register(subparsers) -> None:
    p = subparsers.add_parser("reproduce", help="reproduce a study of the paper (results.json, report.md, figures)")
    studies = p.add_subparsers(dest="study", metavar="STUDY", required=True)
    for name, module in STUDIES.items():
        mod = importlib.import_module(f"anchortools.reproduction.{module}")
        sp = studies.add_parser(name, help=mod.__doc__.strip().splitlines()[0], description=mod.__doc__)
        mod.add_arguments(sp)
        sp.set_defaults(func=mod.run)
