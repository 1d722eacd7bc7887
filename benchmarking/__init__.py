"""The tooling behind benchmark.py, a file per job: rows.py (what runs), sweep.py (running it,
resuming, handing it to a cluster), report.py and claims.py (what RESULTS.md says), cost.py (the
price of an update round), memory.py (what a policy without memory can do where targets are
reported every k steps), planners.py (how fast each way of choosing the targets covers them),
lab.py (the lab sheet's runs), attention.py (Eq. 2 at work, drawn).
None of it is teaching material: the algorithms are the four scripts."""

import functools

import training_run

fail = functools.partial(training_run.refuse, "benchmark")
"""Bad input ends benchmark.py in one sentence and exit status 2, before anything is written."""
