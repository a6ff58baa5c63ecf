"""Helpers shared by the test files."""

import json
import os

import pytest


def _refuse(token):
    raise ValueError(f"{token} is not JSON")


def strict_json_files(root) -> list[str]:
    """Parse every JSON file under `root` with a strict parser (NaN and Infinity refused).

    JSON files are *.json, *.jsonl (each line) and the extension-less metadata files orbax writes
    into checkpoints (any text file that starts with '{' or '['). Returns the paths parsed, relative
    to root; an assertion names the first file that is not strict JSON.
    """
    parsed = []
    for directory, _, names in os.walk(root):
        for name in names:
            path = os.path.join(directory, name)
            try:
                with open(path, encoding="utf-8") as f:
                    text = f.read()
            except (UnicodeDecodeError, OSError):
                continue  # binary: arrays, images, OCDBT data
            is_jsonl = name.endswith(".jsonl")
            if not (is_jsonl or name.endswith(".json") or text.lstrip()[:1] in ("{", "[")):
                continue
            docs = [line for line in text.splitlines() if line.strip()] if is_jsonl else [text]
            for doc in docs:
                try:
                    json.loads(doc, parse_constant=_refuse)
                except ValueError as e:
                    raise AssertionError(f"{path} is not strict JSON: {e}") from None
            parsed.append(os.path.relpath(path, root))
    return sorted(parsed)


@pytest.fixture
def strict_json():
    """strict_json(root) -> the JSON files under root, each parsed strictly (see strict_json_files)."""
    return strict_json_files
