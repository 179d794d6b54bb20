"""Teacher-student distillation (DAgger) for `psc distill` (docs/distillation.md).

Files: perception (the student's height-scan noise model), student (observation, GRU policy and
its ``apply(params, obs, hidden)`` boundary), teacher (frozen teacher parameters), iteration (one
jitted DAgger iteration and its state), session (`DistillSession`, the interface Rust drives),
evaluation (the student in the six-condition evaluation).
"""
