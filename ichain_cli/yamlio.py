"""YAML read safely: the safe loader only, a bound on what its aliases expand to, and every key once."""

from __future__ import annotations

from typing import Any

import yaml

# A pipeline spec or a labels file is a few hundred nodes; anchors and aliases let a few lines stand
# for 10^9 ("billion laughs"), which the loader shares but everything after it (a hash of an
# estimator's parameters, a validation error quoting them) expands.
MAX_NODES = 100_000


class YamlTooLarge(yaml.YAMLError):
    """A document whose aliases expand past MAX_NODES nodes."""


class DuplicateKey(yaml.MarkedYAMLError):
    """A mapping that names one key twice: YAML says keys are unique; the loader would keep the last."""


def load_yaml(text: str, max_nodes: int = MAX_NODES) -> Any:
    """`yaml.safe_load(text)`, refusing a document that would hold more than `max_nodes` nodes once its
    aliases are expanded (counted on the composed node graph, without expanding it). Raises
    yaml.YAMLError (YamlTooLarge for the bound)."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        nodes = _expanded(node, {}, max_nodes)
        if nodes > max_nodes:
            raise YamlTooLarge(f"its aliases expand to more than {max_nodes:,} nodes (line {node.start_mark.line + 1} on); "
                               "a spec is a few hundred: write the values out instead of nesting aliases")
        _check_unique(node, set())
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _check_unique(node: yaml.Node, seen: set[int]) -> None:
    """Raise DuplicateKey at the second occurrence of a scalar key in any mapping (merge keys `<<` aside:
    their keys may be overridden, as YAML says)."""
    if id(node) in seen:
        return
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        first: dict[str, yaml.Node] = {}
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge":
                if key.value in first:
                    raise DuplicateKey(problem=f"duplicate key {key.value!r} (first at line "
                                               f"{first[key.value].start_mark.line + 1}): the later one would win",
                                       problem_mark=key.start_mark)
                first[key.value] = key
            _check_unique(key, seen)
            _check_unique(value, seen)
    elif isinstance(node, yaml.SequenceNode):
        for child in node.value:
            _check_unique(child, seen)


def _expanded(node: yaml.Node, seen: dict[int, int], cap: int) -> int:
    """How many nodes `node` stands for with every alias written out; past `cap` (or a cycle) cap + 1."""
    key = id(node)
    if key in seen:
        return seen[key]
    seen[key] = cap + 1   # while counting: an alias back into itself is unbounded
    if isinstance(node, yaml.MappingNode):
        children = [n for pair in node.value for n in pair]
    elif isinstance(node, yaml.SequenceNode):
        children = list(node.value)
    else:
        children = []
    total = 1
    for child in children:
        total += _expanded(child, seen, cap)
        if total > cap:
            break
    seen[key] = min(total, cap + 1)
    return seen[key]
