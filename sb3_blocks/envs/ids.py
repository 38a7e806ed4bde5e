"""The id grammar of the FetchBlockConstruction family: format, parse, valid values.

An id names one environment configuration.  The original format (Li et al. 2019) is::

    FetchBlockConstruction_{N}Blocks_{Reward}Reward_{Obs}Obs_{R}Rendersize_{S}Stackonly_{Case}Case-v1

sb3-blocks extends it with optional fields (all documented in the README):

* ``{A}to{B}Blocks`` instead of ``{N}Blocks``: diversified batching, the number of
  blocks is drawn uniformly from ``A..B`` at every reset (observations padded to ``B``).
* ``_{M}Maxblocks`` before ``-v1``: observations and goals padded to ``M >= N`` blocks,
  with a ``block_mask`` entry, so that one observation space serves every ``N <= M``.
* ``_Simple`` before ``-v1``: the "Simple case" of Azize 2021 (section 6.3): one block starts at its goal.

The render-size field is also accepted in the paper's spelling ``42RenderSize`` (Azize 2021); the
canonical spelling (the one :func:`format_env_id` writes) is ``42Rendersize``.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any, Dict, Optional, Tuple

#: The largest number of blocks an environment can hold (the original could not reset above 17).
MAX_BLOCKS = 17
#: Reward types, as they appear in an id.
REWARD_TYPES: Tuple[str, ...] = ("Sparse", "Incremental", "Block1Only", "Dense")
#: Goal configurations, as they appear in an id.
CASES: Tuple[str, ...] = ("Singletower", "Pyramid", "Multitower", "All")
#: Observation types.  Only the state observation exists (image observations were broken upstream).
OBS_TYPES: Tuple[str, ...] = ("Dictstate",)
#: Render sizes registered as ids (any positive size can be passed as a constructor argument).
RENDER_SIZES: Tuple[int, ...] = (42, 84)
#: Steps per block in an episode: an episode with N blocks is truncated after ``50 * N`` steps.
STEPS_PER_BLOCK = 50

PREFIX = "FetchBlockConstruction"
VERSION = "v1"

_ID_RE = re.compile(
    r"^(?:(?P<namespace>[A-Za-z_][\w.]*):)?"
    r"FetchBlockConstruction_"
    r"(?:(?P<nmin>\d+)to)?(?P<n>\d+)Blocks_"
    r"(?P<reward>[A-Za-z0-9]+)Reward_"
    r"(?P<obs>[A-Za-z]+)Obs_"
    r"(?P<render>\d+)Render[sS]ize_"
    r"(?P<stack>[A-Za-z]+)Stackonly_"
    r"(?P<case>[A-Za-z]+)Case"
    r"(?:_(?P<maxblocks>\d+)Maxblocks)?"
    r"(?P<simple>_Simple)?"
    r"-v(?P<version>\d+)$"
)

_GRAMMAR = (
    "FetchBlockConstruction_{N|AtoB}Blocks_{Reward}Reward_DictstateObs_{R}Rendersize_"
    "{True|False}Stackonly_{Case}Case[_{M}Maxblocks][_Simple]-v1"
)


def _one_of(name: str, value: Any, valid: Tuple[Any, ...]) -> None:
    if value not in valid:
        raise ValueError(f"unknown {name} {value!r}; valid values: {', '.join(map(str, valid))}")


def check_n_blocks(n_blocks: int, what: str = "n_blocks") -> None:
    """Raise a ``ValueError`` unless ``1 <= n_blocks <= MAX_BLOCKS``."""
    if isinstance(n_blocks, bool) or not isinstance(n_blocks, int) or not 1 <= n_blocks <= MAX_BLOCKS:
        raise ValueError(f"{what} must be an integer in 1..{MAX_BLOCKS}, got {n_blocks!r}")


@dataclasses.dataclass(frozen=True)
class EnvId:
    """The fields of a FetchBlockConstruction id.

    :param n_blocks: number of blocks (the largest number when ``n_blocks_min`` is set)
    :param reward_type: one of :data:`REWARD_TYPES`
    :param case: one of :data:`CASES`
    :param stack_only: whether single-tower goals are full towers (``True``) or mostly on the table
    :param render_size: width and height of rendered frames
    :param obs_type: one of :data:`OBS_TYPES`
    :param n_blocks_min: if set, the number of blocks is drawn from ``n_blocks_min..n_blocks`` per episode
    :param max_blocks: if set, observations are padded to this many blocks
    :param simple_case: whether one block starts at its goal (Azize 2021, section 6.3)
    """

    n_blocks: int
    reward_type: str = "Sparse"
    case: str = "Singletower"
    stack_only: bool = False
    render_size: int = 42
    obs_type: str = "Dictstate"
    n_blocks_min: Optional[int] = None
    max_blocks: Optional[int] = None
    simple_case: bool = False

    def __post_init__(self) -> None:
        check_n_blocks(self.n_blocks)
        _one_of("reward type", self.reward_type, REWARD_TYPES)
        _one_of("case", self.case, CASES)
        _one_of("obs type", self.obs_type, OBS_TYPES)
        if not isinstance(self.stack_only, bool):
            raise ValueError(f"stack_only must be True or False, got {self.stack_only!r}")
        if not isinstance(self.render_size, int) or self.render_size < 1:
            raise ValueError(f"render size must be a positive integer, got {self.render_size!r}")
        if self.n_blocks_min is not None:
            check_n_blocks(self.n_blocks_min, "the smallest number of blocks")
            if self.n_blocks_min >= self.n_blocks:
                raise ValueError(
                    f"a block range {self.n_blocks_min}to{self.n_blocks} must go from a smaller to a larger number"
                )
        if self.max_blocks is not None:
            check_n_blocks(self.max_blocks, "max_blocks")
            if self.max_blocks < self.n_blocks:
                raise ValueError(f"max_blocks ({self.max_blocks}) must be >= the number of blocks ({self.n_blocks})")
        if self.simple_case and (self.n_blocks_min or self.n_blocks) < 2:
            raise ValueError("the Simple case needs at least 2 blocks (one starts at its goal)")

    @property
    def max_episode_steps(self) -> int:
        """The registered episode limit: ``50 * N`` (``50 * B`` for a range ``AtoB``)."""
        return STEPS_PER_BLOCK * self.n_blocks

    def env_kwargs(self) -> Dict[str, Any]:
        """Constructor arguments of :class:`~sb3_blocks.envs.FetchBlockConstructionEnv`."""
        kwargs: Dict[str, Any] = dict(
            n_blocks=self.n_blocks if self.n_blocks_min is None else (self.n_blocks_min, self.n_blocks),
            reward_type=self.reward_type,
            case=self.case,
            stack_only=self.stack_only,
            render_size=self.render_size,
            obs_type=self.obs_type,
        )
        if self.max_blocks is not None:
            kwargs["max_blocks"] = self.max_blocks
        if self.simple_case:
            kwargs["simple_case"] = True
        return kwargs


def format_env_id(env_id: EnvId) -> str:
    """The canonical id string of ``env_id``."""
    blocks = f"{env_id.n_blocks}" if env_id.n_blocks_min is None else f"{env_id.n_blocks_min}to{env_id.n_blocks}"
    out = (
        f"{PREFIX}_{blocks}Blocks_{env_id.reward_type}Reward_{env_id.obs_type}Obs_"
        f"{env_id.render_size}Rendersize_{env_id.stack_only}Stackonly_{env_id.case}Case"
    )
    if env_id.max_blocks is not None:
        out += f"_{env_id.max_blocks}Maxblocks"
    if env_id.simple_case:
        out += "_Simple"
    return f"{out}-{VERSION}"


def parse_env_id(env_id: str) -> EnvId:
    """Parse an id string (an optional ``module:`` prefix is ignored).

    :raises ValueError: naming the grammar or the field that is wrong and its valid values
    """
    if not isinstance(env_id, str):
        raise ValueError(f"an env id must be a string, got {type(env_id).__name__}")
    match = _ID_RE.match(env_id)
    if match is None:
        raise ValueError(f"malformed FetchBlockConstruction id {env_id!r}; expected {_GRAMMAR}")
    fields = match.groupdict()
    if fields["version"] != VERSION[1:]:
        raise ValueError(f"unknown version v{fields['version']} in {env_id!r}; valid: {VERSION}")
    stack = fields["stack"]
    if stack not in ("True", "False"):
        raise ValueError(f"unknown Stackonly value {stack!r} in {env_id!r}; valid values: True, False")
    reward = fields["reward"]
    # The original title-cases its fields; accept any capitalisation of a known value.
    reward = next((r for r in REWARD_TYPES if r.lower() == reward.lower()), reward)
    case = next((c for c in CASES if c.lower() == fields["case"].lower()), fields["case"])
    obs = next((o for o in OBS_TYPES if o.lower() == fields["obs"].lower()), fields["obs"])
    return EnvId(
        n_blocks=int(fields["n"]),
        reward_type=reward,
        case=case,
        stack_only=stack == "True",
        render_size=int(fields["render"]),
        obs_type=obs,
        n_blocks_min=None if fields["nmin"] is None else int(fields["nmin"]),
        max_blocks=None if fields["maxblocks"] is None else int(fields["maxblocks"]),
        simple_case=fields["simple"] is not None,
    )
