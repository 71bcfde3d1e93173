"""One-command reproductions of the paper's studies (``anchortools reproduce ...``).

Each study has a library function that does the work and returns the results dict it wrote:
:func:`~anchortools.studies.continuum.reproduce_continuum` (protocol in ``continuum``,
figures and report in ``continuum_report``) and
:func:`~anchortools.studies.benchmarks.reproduce_benchmarks` (protocol in ``benchmarks``,
with ``benchmarks_config``, ``benchmarks_data``, ``benchmarks_fitting``, ``benchmarks_scoring``;
outputs in ``benchmarks_figures``, ``benchmarks_tables``, ``benchmarks_report``). Their command
line lives in :mod:`anchortools.cli.reproduce`.
"""
