"""Runs openapi-python-client's command line with one workaround for a bug of
the generator (0.29.1): every generated `from_dict` keeps the incoming mapping
in a local named `d`, so a property named `d` (the DH link offset of
`DhLink`) overwrites it and parsing any serial arm fails with
"'float' object has no attribute 'pop'". Treating `d` as a reserved word makes
the generator name the attribute `d_` (the JSON key stays `d`), as it does for
Python's builtins.

Usage: python generate_client.py generate --path openapi.json --output-path DIR ...
"""

import openapi_python_client.strings as strings

strings.RESERVED_WORDS.add("d")

from openapi_python_client.cli import app  # noqa: E402

app()
