"""The paper's experiments: config files, the headless runner, metrics, the console script."""
