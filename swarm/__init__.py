"""Running an experiment: scenarios, launcher, recorder, replay, report and the command line."""
