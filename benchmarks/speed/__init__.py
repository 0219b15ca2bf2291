"""Micro-benchmarks (not tests), each a ratio to a baseline measured in the same process:
``python -m benchmarks.speed.env_step`` (GMDP env steps vs dm_control), ``benchmarks.speed.agent_step``
(eq-tdmpc steps vs tdmpc) and ``benchmarks.speed.equivariant_mlp`` (equivariant MLPs vs the plain MLP)."""
