"""amd-cosim orchestrator: records, FMU build, fmpy master and command line."""
