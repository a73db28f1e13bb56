"""Names, orders and index tables of the handtrack contract (docs/conventions.md#markers, #hand-model).

Every array of 21 markers or 17 joint angles in handtrack uses these orders.
"""

from __future__ import annotations

__all__ = ["CHAIN_JOINTS", "CHAIN_MARKERS", "CHAIN_NAMES", "DIP_NAMES", "DIP_PIP_RATIO", "EULER_NAMES",
           "JOINT_INDEX", "JOINT_NAMES", "LABEL_CLUTTER", "LONG_FINGERS", "MARKER_INDEX", "MARKER_NAMES",
           "N_JOINTS", "N_MARKERS", "PALM_MARKERS", "SLICE_EULER", "SLICE_T", "SLICE_THETA", "SLICE_V",
           "STATE_DIM"]

MARKER_NAMES: tuple[str, ...] = (
    "WRIST",
    "THUMB_TM", "THUMB_MCP", "THUMB_IP", "THUMB_TIP",
    "INDEX_MCP", "INDEX_PIP", "INDEX_DIP", "INDEX_TIP",
    "MIDDLE_MCP", "MIDDLE_PIP", "MIDDLE_DIP", "MIDDLE_TIP",
    "RING_MCP", "RING_PIP", "RING_DIP", "RING_TIP",
    "LITTLE_MCP", "LITTLE_PIP", "LITTLE_DIP", "LITTLE_TIP",
)
N_MARKERS = 21
MARKER_INDEX = {name: i for i, name in enumerate(MARKER_NAMES)}

CHAIN_NAMES: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
LONG_FINGERS: tuple[str, ...] = ("index", "middle", "ring", "little")
# Marker indices of each chain, base (TM or MCP) first, tip last.
CHAIN_MARKERS: dict[str, tuple[int, int, int, int]] = {
    "thumb": (1, 2, 3, 4),
    "index": (5, 6, 7, 8),
    "middle": (9, 10, 11, 12),
    "ring": (13, 14, 15, 16),
    "little": (17, 18, 19, 20),
}
# Markers that define W0 and the palm plane (docs/conventions.md#wrist-frame-w0): WRIST, THUMB_TM and
# the long-finger MCPs.
PALM_MARKERS: tuple[int, ...] = (0, 1, 5, 9, 13, 17)

JOINT_NAMES: tuple[str, ...] = (
    "thumb_tm_abd", "thumb_tm_flex", "thumb_mcp_abd", "thumb_mcp_flex", "thumb_ip_flex",
    "index_mcp_abd", "index_mcp_flex", "index_pip_flex",
    "middle_mcp_abd", "middle_mcp_flex", "middle_pip_flex",
    "ring_mcp_abd", "ring_mcp_flex", "ring_pip_flex",
    "little_mcp_abd", "little_mcp_flex", "little_pip_flex",
)
N_JOINTS = 17
JOINT_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}
# Joint-angle indices of each chain, in DH order of its free joints.
CHAIN_JOINTS: dict[str, tuple[int, ...]] = {
    "thumb": (0, 1, 2, 3, 4),
    "index": (5, 6, 7),
    "middle": (8, 9, 10),
    "ring": (11, 12, 13),
    "little": (14, 15, 16),
}
DIP_NAMES: tuple[str, ...] = ("index_dip_flex", "middle_dip_flex", "ring_dip_flex", "little_dip_flex")
DIP_PIP_RATIO = 2.0 / 3.0  # f_dip_flex = 2/3 f_pip_flex (docs/conventions.md#hand-model)

EULER_NAMES: tuple[str, ...] = ("aa", "fe", "ps")

# Filter state layout (docs/conventions.md#filter-state): x = [T(3) mm, v(3) mm/s, (aa, fe, ps)(3) rad, θ(17) rad].
STATE_DIM = 26
SLICE_T = slice(0, 3)
SLICE_V = slice(3, 6)
SLICE_EULER = slice(6, 9)
SLICE_THETA = slice(9, 26)

# Association labels: 0 = clutter, j + 1 = marker j.
LABEL_CLUTTER = 0
