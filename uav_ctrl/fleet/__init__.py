"""``uav-fleet``, the fleet launcher: its options (:mod:`.options`), checked (:mod:`.option_checks`,
:mod:`.ports`) into a plan (:mod:`.plan`); the run (:mod:`.run`), which starts its processes (:mod:`.launch`,
:mod:`.children`, :mod:`.broker`, :mod:`.sitl`) and writes the run folder (:mod:`.outputs`); what the user sees
(:mod:`.status`, :mod:`.plots`, and the map in a browser: :mod:`.web` serving what :mod:`.mapfeed` reads) and the
run's figures (:mod:`.summary`, read from the files of :mod:`.jsonl`)."""

from .run import FleetRun, RunFailure, main

__all__ = ["FleetRun", "RunFailure", "main"]
