"""The packaged aircraft profiles (TOML files, docs/aircraft.md): ``hap-alpha`` and ``arduplane-sitl``."""
