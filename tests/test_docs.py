"""The documents' committed rows exist: every `experiments/results/...` path that README.md,
BENCHMARKS.md or experiments/FINDINGS.md names (after expanding `{a,b}` and matching `*`, `?`)
is a file or folder of the repository, so that each figure's command finds what it reads."""

import glob
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = ("README.md", "BENCHMARKS.md", os.path.join("experiments", "FINDINGS.md"))
PATH = re.compile(r"experiments/results/[A-Za-z0-9_./{},*?@-]+")
# A path with a placeholder (T the task, M the method, S or K the seed, N a count; RUN, <...>)
# names a family of files, not one: it is left to the concrete paths beside it.
PLACEHOLDER = re.compile(r"(^|[/_])(T|M|K|N)([/_.]|$)|seed[SK]|<|RUN")


def expand_braces(path: str) -> list[str]:
    """'a{b,c}d{e,f}' -> ['abde', 'abdf', 'acde', 'acdf']."""
    match = re.search(r"\{([^{}]*)\}", path)
    if match is None:
        return [path]
    return [p for alt in match.group(1).split(",")
            for p in expand_braces(path[:match.start()] + alt + path[match.end():])]


def named_paths(text: str) -> list[str]:
    """The concrete results paths named in `text` (a row's `@k` line suffix dropped)."""
    paths = []
    for raw in PATH.findall(text):
        for path in expand_braces(raw.rstrip(".,)")):
            path = re.sub(r"@\d+$", "", path)
            if not PLACEHOLDER.search(path):
                paths.append(path)
    return paths


@pytest.mark.fast
def test_expand_braces_and_placeholders():
    assert expand_braces("r/a_{mpc,random}_seed{0,1}.json") == [
        "r/a_mpc_seed0.json", "r/a_mpc_seed1.json", "r/a_random_seed0.json", "r/a_random_seed1.json"]
    text = ("`experiments/results/x/T/mpc/seed*/final.json`, experiments/results/ablate/a_seedS.json and "
            "experiments/results/pv/h_seed{0,1}.jsonl@1.")
    assert named_paths(text) == ["experiments/results/pv/h_seed0.jsonl", "experiments/results/pv/h_seed1.jsonl"]


@pytest.mark.fast
@pytest.mark.parametrize("doc", DOCS)
def test_named_results_exist(doc):
    with open(os.path.join(ROOT, doc), encoding="utf-8") as f:
        paths = named_paths(f.read())
    assert paths, f"{doc} names no results path: the pattern no longer matches"
    missing = sorted({p for p in paths if not glob.glob(os.path.join(ROOT, p))})
    assert not missing, f"{doc} names {len(missing)} results path(s) that do not exist: {missing}"
