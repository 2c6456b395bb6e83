"""The DG agent: the secondary control law (pure) and the agent process around it."""
