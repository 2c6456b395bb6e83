"""Running a scenario: as a swarm of OS processes over Zenoh (``gridswarm run``: launcher,
options, children, failover, the live ``link`` command, the console), or in one process
(``gridswarm simulate``).
"""
