"""``smvs sweep``: robustness maps over many scenarios (docs/sweep.md).

:mod:`.spec` reads and checks the sweep spec, :mod:`.design` expands it into scenarios (a grid,
one axis at a time, or a seeded random design) cut into chunks, :mod:`.engine` runs the chunks
(locally, or on a Dask cluster), :mod:`.table` writes and reads the CSV chunks and the merged
table, :mod:`.figures` draws the maps from the table.
"""
