"""Strict, typed experiment configuration, one module per job.

- ``schema``: the config's dataclasses, each field with its default and its rule, and the choice lists
  the code branches on;
- ``rules``: the rule language (``checked``, ``at_least``, ``one_of``, ...) and the check of a section;
- ``coerce``: the strict conversion between plain trees and dataclasses (types, unknown keys);
- ``loading``: YAML files, ``base:``, ``--set``, key migration, and the checked ways to derive a config;
- ``errors``: :class:`~sbmvtrack.foundation.errors.ConfigError`, which names the key and the file.
"""
