"""Recording a run and reading it back: the recorder process and its receiver, MCAP files
(:mod:`gridswarm.recording.mcap`), Rerun ``.rrd`` files (:mod:`gridswarm.recording.rrd`),
replay, recover, ``ls`` / ``info``, and the report of a recorded run.
"""
