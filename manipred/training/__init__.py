"""Training: the pipeline (plan -> train -> tune -> test -> write), the lockstep engine, crossval, loggers, sweeps."""
