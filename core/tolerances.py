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

#: A closed body's enclosed volume at most this times its area^1.5 is rounding (two coincident
#: layers sewn at their rim enclose none): its outside is undefined and it stays two-sided
#: (core.sheets.closed_bodies). Sums of ~1e5 triples products round at ~1e-12 of them.
CLOSED_VOLUME_REL = 1e-9

#: A sheet's perimeter less twice its joined edges at most this times its faces' perimeters
#: is 0 up to rounding: a closed sheet (core.bake's sheet sizes).
CLOSED_PERIMETER_REL = 1e-9

#: Largest vertex coordinate accepted (scene units). Face geometry squares and multiplies
#: coordinates (edge lengths, areas, cross products): beyond ~1e150 they overflow to inf, and
#: far below that a mesh is no longer anything a scene holds; 1e30 leaves every product
#: finite with room to spare.
MAX_COORDINATE = 1e30

#: Smallest voxel edge accepted, absolute (scene units): the bake works with h^2 and h^3
#: (areas and volumes in voxel units), which stay normal floats above ~1e-100.
MIN_VOXEL_SIZE = 1e-100

#: Smallest voxel edge accepted relative to the largest coordinate of the grid: a voxel
#: thinner than this is not resolved by float64 positions (spacing ~2.2e-16 of the value).
MIN_VOXEL_REL = 1e-12
#: Two opposite-facing layers whose corners all lie within this distance (in voxel units) of
#: each other's plane are one thin shell (core.shells) and count once. The volume model
#: cannot resolve structure far below a voxel: a leaf built as two layers a millimetre apart
#: is one surface at voxel scale (third-party foliage: ~0.01-0.05 voxel from 50^3 to 256^3),
#: while the walls of a pot or a trunk (several millimetres, ~0.5 voxel at 128^3) stay two.
SHELL_GAP_VOXEL = 0.1

#: ...and whose normals are opposite within this angle: the two layers of a curved leaf are
#: parallel triangle for triangle to a few degrees; cards crossing at a wider angle never
#: pair (they also fail the plane distance away from their crossing line).
SHELL_ANGLE_DEG = 15.0

#: A piece's texture mean (core.texture_lookup) against the image's exhaustive average over
#: its UV footprint: mean absolute error of alpha and of (alpha-weighted) colour, on real
#: textures and where hard colour edges run through the pieces (issue 12's targets).
TEXTURE_MEAN_ABS = 0.01
TEXTURE_MEAN_ABS_EDGE = 0.03

#: Largest density -> attenuation factor a render accepts: the marcher's extinction is float32
#: (max ~3.4e38), and gamma times a density (voxel units, ~1..1e3) must stay finite there.
MAX_GAMMA = 1e30
