"""Steering: what forcing to apply. :mod:`.steering` inverts Phi (a heading to a forcing);
:mod:`.controller` closes the loop for one robot, on the measurements of :mod:`.pose_fit` and
the course guidance of :mod:`.guidance`; :mod:`.ensemble_response` and the :mod:`.ensemble`
package plan one forcing for many robots.

Imports the model only: a controller never reaches into the simulated world.
"""
