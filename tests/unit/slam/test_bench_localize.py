"""`lasernav bench localize` runs end to end (a tiny configuration) and prints one JSON line last."""

from __future__ import annotations

import argparse
import json

from services.slam import bench_localize


def test_bench_localize_tiny_run(capsys):
    parser = argparse.ArgumentParser()
    bench_localize.add_arguments(parser)
    args = parser.parse_args(["--maps", "complex", "--sections", "reloc", "--poses", "2", "--still"])
    assert bench_localize.run(args) == 0
    out = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(out[-1])
    reloc = figures["reloc"][0]
    assert figures["bench"] == "localize" and reloc["map"] == "complex" and reloc["poses"] == 2
    assert reloc["wrong"] == 0 and reloc["found"] + sum(reloc["not_found_reasons"].values()) == 2


def test_bench_localize_rejects_unknown_names(capsys):
    parser = argparse.ArgumentParser()
    bench_localize.add_arguments(parser)
    assert bench_localize.run(parser.parse_args(["--maps", "atlantis"])) == 2
    assert "unknown" in capsys.readouterr().err
