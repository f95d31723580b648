"""Joint sets and sensor layouts, mirrored from `plugin/skeleton.rs` (the Rust core is the reference)."""

SMPL24_NAMES = [
    "pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle", "spine3",
    "l_foot", "r_foot", "neck", "l_collar", "r_collar", "head", "l_shoulder", "r_shoulder", "l_elbow",
    "r_elbow", "l_wrist", "r_wrist", "l_hand", "r_hand",
]
SMPL24_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
ANCHOR_NAMES = ["anchor_o", "anchor_x", "anchor_z"]

LAYOUTS = {
    "feet": [0, 15, 20, 21, 10, 11],
    "knees": [0, 15, 20, 21, 4, 5],
    # An animal's dataset holds only its sites (`wip-mocap dataset build --layout quadruped`: withers, head,
    # front left, front right, rear left, rear right), so these index the dataset's nodes, not SMPL joints.
    "quadruped": [0, 1, 2, 3, 4, 5],
}

# Left/right partner of each site of a sites-only layout, for mirroring.
SITE_MIRROR = {"quadruped": [0, 1, 3, 2, 5, 4]}

PELVIS, HEAD = 0, 15

# The joints above spine1 (its descendants): what body-part mixing takes from another clip.
UPPER_BODY = [6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23]


def end_effector_nodes(variant: str, layout: str) -> list[int]:
    """The output nodes EEE averages over: the layout's non-root sites (WiP-H: their joint indices; WiP-SI,
    whose outputs are the sites themselves: 1..)."""
    sites = LAYOUTS[layout]
    return sites[1:] if variant == "h" else list(range(1, len(sites)))

# Left/right partner of every SMPL joint, for mirroring.
MIRROR = [0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20, 23, 22]

BONES = [(p, c) for c, p in enumerate(SMPL24_PARENTS) if p >= 0]
