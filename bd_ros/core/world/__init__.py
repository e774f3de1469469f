"""The world in time: robots stepped through simulated seconds. :mod:`.cell` (robots in one
fluid) advances the model, one stepper for all; :mod:`.simulator` is the single robot, a cell
of one; :mod:`.schedule` holds forcing schedules; :mod:`.tracker` is the simulated camera;
:mod:`.build` makes all of these from a parameter set and :mod:`.limits` bounds the commands;
:mod:`.ticker` is the dynamics node's tick (commands, watchdog, schedules, lockstep) on a node
clock.

Imports the model only.
"""
