"""Config groups, installed as `crl.conf` (see pyproject.toml). YAML files hold only differences from
the typed defaults in `crl/config.py`."""
