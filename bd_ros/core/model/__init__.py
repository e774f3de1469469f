"""The physics, with no notion of time passing: the robot and its dimensionless groups
(:mod:`.params`), the forcing (:mod:`.forcing`), the averaged rates and their regimes
(:mod:`.averaged`), the full model (:mod:`.full`), thermal noise (:mod:`.noise`), the compiled
kernels (:mod:`._kernels`), maps of the regimes (:mod:`.maps`), the averaged model's error
against the full one (:mod:`.validation`) and the angle convention (:mod:`.angles`).

The lowest floor of the core: it imports nothing else of bd_ros.
"""
