"""``anchortools reproduce STUDY``: regenerate a study of the paper, with its report."""

from __future__ import annotations

import importlib

#: Studies, each implemented by the module of :mod:`anchortools.reproduction` of that name.
STUDIES = ("continuum", "benchmarks")


def register(subparsers) -> None:
    p = subparsers.add_parser("reproduce", help="reproduce a study of the paper (results.json, report.md, figures)")
    studies = p.add_subparsers(dest="study", metavar="STUDY", required=True)
    for name in STUDIES:
        mod = importlib.import_module(f"anchortools.reproduction.{name}")
        sp = studies.add_parser(name, help=mod.__doc__.strip().splitlines()[0], description=mod.__doc__)
        mod.add_arguments(sp)
        sp.set_defaults(func=mod.run)
