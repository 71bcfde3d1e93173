"""Learning from any FMU (``anchortools learn``): settling, the job and its report."""
