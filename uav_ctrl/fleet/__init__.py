"""``uav-fleet``, the fleet launcher: the run (:mod:`.run`), its options (:mod:`.plan`), the child processes
(:mod:`.children`, :mod:`.broker`), what the user sees (:mod:`.status`, :mod:`.plots`, and the map in a browser:
:mod:`.web` serving what :mod:`.mapfeed` reads) and the run's figures (:mod:`.summary`, read from the files of
:mod:`.jsonl`)."""

from .run import FleetRun, RunFailure, main

__all__ = ["FleetRun", "RunFailure", "main"]
