"""The paper's evaluation protocol: trials, statistics, results files, runners and tables."""
