"""Fixtures shared by the bringup tests that run ROS in subprocesses."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from hdagap_bringup.orchestrator import free_domain_id


@pytest.fixture
def ros_env(tmp_path: Path) -> Iterator[dict[str, str]]:
    """Environment for ROS subprocesses: a reserved free domain, localhost discovery, logs here."""
    with free_domain_id() as domain:
        yield {
            **os.environ,
            "ROS_DOMAIN_ID": str(domain),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "ROS_LOG_DIR": str(tmp_path / "ros_log"),
            "PYTHONUNBUFFERED": "1",
        }


def _refuse(constant: str) -> None:
    raise ValueError(f"not JSON: {constant}")


@pytest.fixture
def strict_json_loads() -> Callable[[str], Any]:
    """``json.loads`` that refuses ``Infinity``, ``-Infinity`` and ``NaN``, as jq and
    ``JSON.parse`` do (Python's own parser takes them)."""
    return lambda text: json.loads(text, parse_constant=_refuse)
