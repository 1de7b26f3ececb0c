"""Reading a built data set back: validation, HTML report, point-set metrics and pictures."""
