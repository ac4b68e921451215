"""Checkpoints: the deployable policy as safetensors plus JSON metadata, loadable without torch.

A policy file holds, for a fleet of N agents, the stacked online-network weights ``layer{i}.weight [N, in, out]``
and ``layer{i}.bias [N, out]`` (float32), and in the safetensors header's metadata one JSON document (key
``mad_ddqn``) saying what the weights mean: format and spec versions, the observation normalisation and action
steps (:class:`policies.mdp.AgentSpec`), fleet size, layer sizes, scenario, training configuration, the budget
actually run, seed, final metrics and package version. A ``.json`` copy of that document sits beside the file for
people. Loading refuses, with a message saying why, any file of another format, version or shape, or with a
NaN or infinite weight.

:class:`NumpyPolicy` runs the loaded network with numpy alone: the flying agent needs neither torch nor the
simulator.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from .mdp import N_ACTIONS, SPEC_VERSION, SPEC_VERSIONS, AgentSpec
from .stacked import fleet_batch, from_fleet_batch, stacked_forward

__all__ = ["CheckpointError", "NumpyPolicy", "load_policy", "read_metadata", "read_stacked", "save_policy",
           "network_sizes", "shipped_policy_path", "stacked_layers", "write_stacked", "FORMAT"]

FORMAT = "mad-ddqn-policy"
FORMAT_VERSION = 1
_META_KEY = "mad_ddqn"


class CheckpointError(ValueError):
    """A policy file that cannot be used, and why."""


class NumpyPolicy:
    """Greedy MAD-DDQN fleet policy on stacked numpy weights; ``act(obs [..., N, 5]) -> actions [..., N]``."""

    name = "mad-ddqn"

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], metadata: dict[str, Any]):
        self.layers = layers
        self.metadata = metadata
        self.n_agents = layers[0][0].shape[0]
        self.spec = AgentSpec.from_dict(metadata["agent_spec"])

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """``Q [..., N, A]`` for observations ``[..., N, obs_dim]`` (agent j's row goes through network j)."""
        dim = self.spec.obs_dim
        if np.shape(obs)[-2:] != (self.n_agents, dim):
            raise ValueError(f"observations must end in ({self.n_agents}, {dim}), got {np.shape(obs)}")
        x, lead = fleet_batch(obs, self.n_agents)
        return from_fleet_batch(stacked_forward(self.layers, x), lead)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.q_values(obs).argmax(axis=-1)

    def agent(self, j: int) -> NumpyPolicy:
        """The policy of agent ``j`` alone (a fleet of one), for a single drone's daemon."""
        if not 0 <= j < self.n_agents:
            raise CheckpointError(f"agent index {j} is outside this {self.n_agents}-agent policy")
        return NumpyPolicy([(w[j:j + 1], b[j:j + 1]) for w, b in self.layers], {**self.metadata, "agent_index": j})


def save_policy(path: str | Path, layers: list[tuple[np.ndarray, np.ndarray]], metadata: dict[str, Any]) -> Path:
    """Write ``layers`` and ``metadata`` (format fields are added) as safetensors plus a ``.json`` copy."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    spec_version = metadata.get("agent_spec", {}).get("version", SPEC_VERSION)
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "spec_version": spec_version,
            "n_agents": int(layers[0][0].shape[0]),
            "layer_sizes": [int(layers[0][0].shape[1])] + [int(w.shape[2]) for w, _ in layers], **metadata}
    return write_stacked(path, layers, meta)


def write_stacked(path: Path, layers: list[tuple[np.ndarray, np.ndarray]], meta: dict[str, Any]) -> Path:
    """Stacked ``layers`` as float32 safetensors with ``meta`` in the header, written atomically, and a ``.json``
    copy of ``meta`` beside it: the file layout of every policy kind of this project."""
    tensors = {}
    for i, (w, b) in enumerate(layers):
        tensors[f"layer{i}.weight"] = np.ascontiguousarray(w, dtype=np.float32)
        tensors[f"layer{i}.bias"] = np.ascontiguousarray(b, dtype=np.float32)
    text = json.dumps(meta, indent=2, default=_json_default)
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp), metadata={_META_KEY: text})
    tmp.replace(path)
    path.with_suffix(".json").write_text(text + "\n")
    return path


def read_metadata(path: Path) -> dict[str, Any]:
    """The metadata of a policy file of any kind, from its header alone; refuses what is not one, saying why."""
    if not path.is_file():
        raise CheckpointError(f"no policy file at {path}")
    try:
        with open(path, "rb") as fh:  # the header: 8-byte length, then JSON with __metadata__
            length = int.from_bytes(fh.read(8), "little")
            if not 0 < length <= path.stat().st_size - 8:  # garbage would ask for exabytes
                raise ValueError(f"header length {length} does not fit the file")
            header = json.loads(fh.read(length))
    except (OSError, ValueError, RecursionError) as exc:  # RecursionError: "[[[[..." nested past the parser
        raise CheckpointError(f"{path} is not a safetensors policy file: {exc}") from exc
    table = header.get("__metadata__", {}) if isinstance(header, dict) else {}
    if not isinstance(table, dict):
        raise CheckpointError(f"{path}: the header's __metadata__ is a JSON {_json_kind(table)}, not an object of "
                              "strings")
    raw = table.get(_META_KEY)
    if raw is None:
        raise CheckpointError(f"{path} has no MAD-DDQN metadata (not written by this project's save_policy)")
    if not isinstance(raw, str):
        raise CheckpointError(f"{path}: metadata {_META_KEY!r} is a JSON {_json_kind(raw)}, not a string holding "
                              "a JSON object")
    try:
        meta = json.loads(raw)
    except (ValueError, RecursionError) as exc:
        raise CheckpointError(f"{path}: metadata {_META_KEY!r} is not JSON: {exc}") from exc
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: metadata {_META_KEY!r} is a JSON {_json_kind(meta)}, not an object")
    return meta


def network_sizes(path: Path, meta: dict[str, Any]) -> tuple[int, list[int]]:
    """``meta``'s fleet size and layer sizes, checked: the shapes every tensor is judged by."""
    n, sizes = meta.get("n_agents"), meta.get("layer_sizes")
    if not _is_positive_int(n):
        raise CheckpointError(f"{path}: metadata n_agents {_wrong(meta, 'n_agents', 'must be a positive integer')}")
    if not isinstance(sizes, list) or len(sizes) < 2 or not all(map(_is_positive_int, sizes)):
        rule = "must be a list of two or more positive integers"
        raise CheckpointError(f"{path}: metadata layer_sizes {_wrong(meta, 'layer_sizes', rule)}")
    return n, sizes


def read_stacked(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The tensors and the metadata of a policy file of any kind."""
    meta = read_metadata(path)
    try:
        return load_file(str(path)), meta
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{path} is not a safetensors policy file: {exc}") from exc


def stacked_layers(path: Path, tensors: dict[str, np.ndarray], meta: dict[str, Any],
                   n_agents: int | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The ``(weight [N, in, out], bias [N, out])`` pairs that ``meta["layer_sizes"]`` announces, every weight
    finite, nothing else in the file; ``n_agents``, if given, must be the fleet's N."""
    n, sizes = network_sizes(path, meta)
    layers = []
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        w, b = tensors.get(f"layer{i}.weight"), tensors.get(f"layer{i}.bias")
        if w is None or b is None or w.shape != (n, fan_in, fan_out) or b.shape != (n, fan_out):
            raise CheckpointError(
                f"{path}: layer {i} should be weight {(n, fan_in, fan_out)} and bias {(n, fan_out)}, found "
                f"{None if w is None else w.shape} and {None if b is None else b.shape}")
        for name, tensor in ((f"layer{i}.weight", w), (f"layer{i}.bias", b)):
            bad = int(tensor.size - np.count_nonzero(np.isfinite(tensor)))
            if bad:  # a diverged training run or a damaged file: such a network acts on garbage
                raise CheckpointError(f"{path}: tensor {name} holds {bad} non-finite values (NaN or infinite) of "
                                      f"{tensor.size}; every weight must be finite")
        layers.append((w, b))
    if len(tensors) != 2 * len(layers):
        raise CheckpointError(f"{path}: unexpected tensors {sorted(tensors)}")
    if n_agents is not None and n_agents != n:
        raise CheckpointError(f"{path} is a policy for {n} UAVs, not {n_agents}")
    return layers


def load_policy(path: str | Path, n_agents: int | None = None) -> NumpyPolicy:
    """Load a policy file; ``n_agents``, if given, must match the fleet it was trained for."""
    path = Path(path)
    tensors, meta = read_stacked(path)
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format {meta.get('format')!r} version {meta.get('format_version')!r}; "
                              f"this code reads {FORMAT!r} version {FORMAT_VERSION}")
    if meta.get("spec_version") not in SPEC_VERSIONS:
        raise CheckpointError(f"{path}: observation/action spec version {meta.get('spec_version')}, but this code "
                              f"reads versions {', '.join(map(str, SPEC_VERSIONS))}; retrain or use a matching release")
    try:
        spec = AgentSpec.from_dict(meta["agent_spec"])
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: bad agent spec in metadata: {exc}") from exc
    _, sizes = network_sizes(path, meta)
    if sizes[0] != spec.obs_dim or sizes[-1] != N_ACTIONS:
        raise CheckpointError(
            f"{path}: network maps {sizes[0]} -> {sizes[-1]}, the spec needs {spec.obs_dim} -> {N_ACTIONS}")
    layers = stacked_layers(path, tensors, meta, n_agents)
    try:
        return NumpyPolicy(layers, meta)
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: bad agent spec in metadata: {exc}") from exc


def shipped_policy_path(n_uavs: int, prefix: str = "mad_ddqn") -> Path:
    """The policy shipped in ``policies/checkpoints/`` for a fleet of ``n_uavs``; names the sizes there are.

    ``prefix``: ``mad_ddqn`` (the project's recipe, the default) or ``mad_ddqn_letter`` (the letter's recipe).
    """
    folder = Path(str(resources.files("policies").joinpath("checkpoints")))
    path = folder / f"{prefix}_n{n_uavs}.safetensors"
    if not path.is_file():
        have = sorted(int(p.stem.rsplit("_n", 1)[-1]) for p in folder.glob(f"{prefix}_n*.safetensors"))
        raise CheckpointError(f"no shipped {prefix} policy for {n_uavs} UAVs; shipped fleet sizes: {have or 'none'}")
    return path


def _is_positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def _wrong(meta: dict[str, Any], key: str, rule: str) -> str:
    """``is missing``, or ``RULE, got VALUE`` as JSON (a long value cut short: the message stays one line)."""
    if key not in meta:
        return "is missing"
    text = json.dumps(meta[key])
    return f"{rule}, got {text if len(text) <= 60 else text[:57] + '...'}"


def _json_kind(value: Any) -> str:
    """The JSON name of a decoded value's type, as a person reading the header sees it."""
    names = {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null"}
    return names.get(type(value), "number")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float | int | str):
        return value
    raise TypeError(f"cannot store {type(value).__name__} in policy metadata")
