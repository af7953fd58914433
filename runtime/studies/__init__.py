"""Studies: one fault study, the paper's cases, Monte Carlo campaigns."""
