"""The fleet: the simulated cells of pegvs on a Ray cluster (the extra ``pegvs[fleet]``).

- :mod:`plant.fleet.collect`: ``vsdata build --source sim --ray ... --workers N``, the
  insertions of one build collected by N actors, each keeping its compiled model and GL
  context, written in order through the one dataset writer (equal, bit for bit, to the
  single-process build of the same seed on one node and GL driver).
- :mod:`plant.fleet.configure`: ``vsplant configure --cards PH,LED,... --ray ...``, each
  card's loop (Fig. 2) an actor, its trainings Ray tasks, one registry.

Ray is imported only when a command is given ``--ray`` (:func:`vsdata.fleet.connect`).
"""
