"""Controller auto-tuning (issue 5): the paper's loop structure re-tuned against margin goals.

Layers, bottom to top: `spec` (tuning specs as TOML), `structure` (tunable parameters of a
design), `plant` (the fitted plant at several reel radii, sampled with its delay), `loopresp`
(loop responses with one loop broken and the other closed, eq. (21)), `verify` (margins
independent of the optimisers), `nlp` (CasADi/IPOPT), `convex` (cvxpy/Clarabel) and `tuner`
(the whole run, `tune` -> `TuneResult`).
"""
