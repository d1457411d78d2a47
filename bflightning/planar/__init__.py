"""The point mass's robot models: the FCL collision checker of planar scenes
(:mod:`.collision2d`). Its worlds and expert data live in :mod:`bflightning.scenes.planar`."""
