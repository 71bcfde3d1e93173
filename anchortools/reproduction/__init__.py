"""One-command reproductions of the paper's studies (``anchortools reproduce ...``).

Each module exposes ``add_arguments(parser)`` and ``run(args) -> int`` for the CLI, plus a
library function that does the work and returns the results dict it wrote.
"""
