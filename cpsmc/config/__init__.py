"""From Hydra's composed config to built objects: the schemas, resolvers and
composition (:mod:`.compose`), the compositions a process remembers under a
key of all they read (:mod:`.composition_memo`), the one place of private
Hydra use (:mod:`.hydra_private`), the composed config as typed objects,
made once (:mod:`.typed`), validation and construction of an experiment
(:mod:`.build`) and Hydra's exceptions as one line (:mod:`.explain`).
"""
