"""The reproduction of Table I: the resumable pipeline, its report, the findings, the plots."""
