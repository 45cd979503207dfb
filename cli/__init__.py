"""The ``towerscan`` command line: the top layer, over the pipeline and the batch workflows."""
