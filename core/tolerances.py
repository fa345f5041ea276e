"""Every numerical tolerance of the core, in one place, with the reason for its size."""

#: Vertex coordinates within this distance (in voxel units) of a grid plane are snapped onto
#: it before clipping, so faces meant to lie on a plane are treated as lying on it despite
#: the rounding of ``(p - origin) / h`` (~1e-16 relative). Cuts move by at most this much;
#: areas do not change (they come from barycentric coordinates, see core.clip).
SNAP_VOXEL = 1e-9

#: A face whose area is at most this times its longest edge squared is degenerate (a
#: repeated vertex or a sliver thinner than ~1e-14 of its length) and is dropped.
DEGENERATE_AREA_REL = 1e-14

#: A clipped piece whose barycentric area is at most this fraction of its parent face is a
#: touching contact (an edge or vertex on a voxel face), not a piece, and is dropped.
PIECE_AREA_REL = 1e-13

#: A piece's texture mean (core.texture_lookup) against the image's exhaustive average over
#: its UV footprint: mean absolute error of alpha and of (alpha-weighted) colour, on real
#: textures and where hard colour edges run through the pieces (issue 12's targets).
TEXTURE_MEAN_ABS = 0.01
TEXTURE_MEAN_ABS_EDGE = 0.03
