"""The world in time: robots stepped through simulated seconds. :mod:`.simulator` (one robot)
and :mod:`.cell` (many robots in one fluid) advance the model; :mod:`.schedule` holds forcing
schedules; :mod:`.tracker` is the simulated camera; :mod:`.ticker` is the dynamics node's tick
(commands, watchdog, schedules, lockstep) on a node clock.

Imports the model only.
"""
