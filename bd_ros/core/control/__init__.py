"""Steering: what forcing to apply. :mod:`.steering` inverts Phi (a heading to a forcing),
:mod:`.controller` closes the loop for one robot, :mod:`.ensemble_response` and
:mod:`.ensemble` plan one forcing for many robots.

Imports the model only: a controller never reaches into the simulated world.
"""
