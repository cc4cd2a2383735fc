"""The one config loader of every command: TOML files into the frozen config dataclasses.

    read_toml(path) -> dict            the file's tables; ConfigError naming the path for a
                                       missing file, a folder, text that is not UTF-8 or a
                                       TOML syntax error (tomllib's line and column kept)
    read_toml_text(path) -> (dict, str)  the same and the file's text
    from_table(cls, table, path, problems=None, ...) -> cls
                                       strict build of a (nested) config dataclass from a
                                       TOML table at the dotted `path`
    section(raw, name, problems) -> (table, prefix)
                                       the [name] table of a document (other top-level
                                       tables are reported) or a bare table
    Problems                           collects every problem of a file, raises one ConfigError
    load_file(path, build)             build(read_toml(path)) with the path on its errors

Strict means: unknown tables and keys are reported with their dotted path (`triaxial.tset`,
`material.packing.presure`), a close match and the valid names; every value is checked
against its field's type (text for a number, a list for a scalar, a boolean or NaN for an
integer, a float with a fraction for an integer, NaN/inf anywhere: TOML's nan and inf are
never a valid setting) before the dataclass's own range checks run; and every problem of a
file is reported in one ConfigError, one per line, not only the first.

How the dataclass's own checks (`__post_init__`, which stop at the first bad value) are made
to report every bad field: the dataclass is built with every given value; when that raises
a ConfigError whose message starts with the name of a given field (the check_* functions
name their field first), the problem is kept, that field falls back to its default and the
build is tried again, until it succeeds or fails on something no single field explains (a
cross-field check; then that message is kept too).

The loader is split by concern: jaxdem.config.problems (collecting problems, the wording of
messages), jaxdem.config.toml_io (reading and writing TOML text), jaxdem.config.build (the
strict build of dataclasses and mappings from tables). Import from jaxdem.config itself.
"""
from jaxdem.config.build import from_schema, from_table, load_file, section
from jaxdem.config.problems import Problems, describe, join, missing_table, suggest, unknown
from jaxdem.config.toml_io import (dumps_toml, read_toml, read_toml_text,  # noqa: F401
                                    toml_string, toml_value)
from jaxdem.validation import ConfigError

__all__ = ["ConfigError", "Problems", "read_toml", "read_toml_text", "from_table", "section",
           "from_schema", "load_file", "suggest", "join", "describe", "unknown", "missing_table"]
