"""gridswarm: the experiments of the project, and the ``gridswarm`` command line.

One subpackage per job:

- :mod:`gridswarm.experiment`: scenario files, run metadata, the in-process engine, the
  report's metrics and the plots of a run (no bus, no files but the plots);
- :mod:`gridswarm.recording`: the recorder process and its receiver, MCAP files (writer and
  reader), ``.rrd`` files (writer, series, layout), replay, recover, listing, and the report
  of a recorded run;
- :mod:`gridswarm.run`: running a scenario, as a swarm of processes (launcher, options,
  children, failover, the live link command, the console) or in one process (``simulate``);
- :mod:`gridswarm.analysis`: the sampled closed loop linearised, its modes and stability
  limits, the ``modes`` command and the loop-aware ``select``;
- :mod:`gridswarm.sweep`: study files, the Dask runner, study plots and answer tables.

The command line is :mod:`gridswarm.cli`; :mod:`gridswarm.files` and
:mod:`gridswarm.run_folders` are the files every command reads and writes.
"""
