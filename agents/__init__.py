"""The DG agent: the secondary control law (pure), what its tick waits for, the agent process.

Modules: :mod:`agents.control` (the control law as a pure step), :mod:`agents.inbox` (the
inputs one tick waits for, lockstep or realtime), :mod:`agents.process` (the process on the bus).
"""
