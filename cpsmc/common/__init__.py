"""Shared vocabulary below every layer: one-line config errors (:mod:`.errors`),
parameter checks (:mod:`.checks`), the registries of extensions (:mod:`.registry`),
the environment switches (:mod:`.settings`), who may write a directory cpsmc
trusts (:mod:`.trust`), where the package's data files are (:mod:`.resources`),
schemas made from physics dataclasses (:mod:`.schema`), SIGINT/SIGTERM as a
request to stop (:mod:`.stopping`) and the code a class depends on, hashed
(:mod:`.codehash`, which asks :mod:`.importlib_private` which distributions
provide a top-level name). Imports nothing else of cpsmc.
"""
