"""``python -m benchmarks``: the comparison of methods, Table 1 and the panel output loop (the paper-scale
run is separate)."""

from benchmarks import compare, panel_loop, table1

compare.main()
table1.main()
panel_loop.main()
