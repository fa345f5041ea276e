"""aniso3dtex core: polygons -> exact voxel clipping -> anisotropic 3D textures -> files and
images. Pure NumPy; never imports bpy (a test enforces it)."""

__version__ = "0.1.0"
