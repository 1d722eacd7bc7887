"""The tooling behind benchmark.py, a file per job: rows.py (what runs), sweep.py (running it,
resuming, handing it to a cluster), report.py and claims.py (what RESULTS.md says), cost.py (the
price of an update round). None of it is teaching material: the algorithms are the four scripts."""
