"""The experiments' settings: one module per script of `experiments/`, each holding that script's
`Config` (a frozen dataclass of every setting that changes its result) and `PRESETS` (named
overrides). The scripts parse them with `gg.config.parse_config` (`--preset NAME`,
`--set key=value`); each module's docstring gives the commands that run it."""
