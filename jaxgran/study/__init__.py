"""The experiment as a user runs it: the config file (`config`) and its typed values for the
layers below (`specs`: the only place a config dict becomes `ContactParams`, `PackingSpec`,
`AnalysisSpec`, `FieldSpec`, `RunSettings`, `RunView`), one run into a folder
(`experiment`), scans and resumable sweeps (`scans`), sensitivities (`sensitivity`) and the
checks of input files (`inputs`). The command line (`jaxgran/cli.py`) only calls these."""
