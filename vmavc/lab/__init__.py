"""The lab: what measures VMAV-C rather than runs it. The comparison of methods in the same
dream (:mod:`vmavc.lab.compare` and its registry of methods), evolution strategies in the dream
(CMA-ES, PGPE), the model-free SB3 rows from pixels, the dream temperature sweep, the hazard and
fidelity diagnostics and the report. The core (envs -> data -> models -> train -> agents ->
pipeline) imports nothing from here."""
