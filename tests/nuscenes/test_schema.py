"""Table schema, deterministic tokens and the constant tables (beyondsight.nuscenes.schema)."""

from __future__ import annotations

import ast
import inspect
import re
import subprocess
import sys

import pytest
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.color_map import get_colormap

from beyondsight.core.classes import ATTRIBUTE_NAMES, NUSCENES_CATEGORIES
from beyondsight.nuscenes.schema import (
    REQUIRED_FIELDS,
    TABLE_NAMES,
    attribute_table,
    attribute_token,
    category_table,
    category_token,
    make_token,
    visibility_table,
    visibility_token,
)


def test_table_names_are_the_devkit_tables():
    source = inspect.getsource(NuScenes.__init__)
    listed = ast.literal_eval(re.search(r"self\.table_names = (\[.*?\])", source, re.S).group(1))
    assert list(TABLE_NAMES) == listed
    assert set(REQUIRED_FIELDS) == set(TABLE_NAMES)
    assert all(fields[0] == "token" for fields in REQUIRED_FIELDS.values())


def test_make_token_is_deterministic_hex_and_type_sensitive():
    t = make_token("sample", "scene-0", 3)
    assert re.fullmatch(r"[0-9a-f]{32}", t)
    assert t == make_token("sample", "scene-0", 3)
    assert t != make_token("sample", "scene-0", "3")
    assert make_token("ab", "c") != make_token("a", "bc")


def test_make_token_is_the_same_in_another_process():
    code = (
        "from beyondsight.nuscenes.schema import make_token; print(make_token('sample', 'scene-0', 3, 0.5))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == make_token("sample", "scene-0", 3, 0.5)


def test_category_table_has_all_23_with_nuscenes_lidarseg_index():
    table = category_table()
    assert [r["name"] for r in table] == list(NUSCENES_CATEGORIES)
    assert all(list(r) == list(REQUIRED_FIELDS["category"]) for r in table)
    colormap_order = list(get_colormap())  # the lidarseg class order: index = position
    assert all(r["index"] == colormap_order.index(r["name"]) for r in table)
    assert len({r["token"] for r in table}) == 23
    assert all(r["description"] for r in table)
    assert table[8]["token"] == category_token("vehicle.car")


def test_attribute_and_visibility_tables():
    attrs = attribute_table()
    assert [r["name"] for r in attrs] == list(ATTRIBUTE_NAMES)
    assert attrs[0]["token"] == attribute_token(ATTRIBUTE_NAMES[0])
    vis = visibility_table()
    assert [(r["token"], r["level"]) for r in vis] == [
        ("1", "v0-40"),
        ("2", "v40-60"),
        ("3", "v60-80"),
        ("4", "v80-100"),
    ]
    assert vis[0]["description"] == "visibility of whole object is between 0 and 40%"


@pytest.mark.parametrize(
    ("fraction", "token"),
    [(0.0, "1"), (0.39, "1"), (0.4, "2"), (0.59, "2"), (0.6, "3"), (0.79, "3"), (0.8, "4"), (1.0, "4")],
)
def test_visibility_bins(fraction, token):
    assert visibility_token(fraction) == token


def test_unknown_names_and_bad_fractions_are_refused():
    with pytest.raises(KeyError, match="spaceship"):
        category_token("vehicle.spaceship")
    with pytest.raises(KeyError, match="flying"):
        attribute_token("vehicle.flying")
    for bad in (-0.1, 1.1, float("nan")):
        with pytest.raises(ValueError):
            visibility_token(bad)
