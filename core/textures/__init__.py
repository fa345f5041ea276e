"""The three texture types, side by side behind one interface (``base.Texture``):
``isotropic`` (the classic scalar texel), ``basic`` (fixed-direction spheres, docs/method.md#31-the-basic-type)
and ``improved`` (the pieces' own normals, docs/method.md#32-the-improved-type)."""
from .base import Texture
from .basic import BasicTexture
from .improved import ImprovedTexture
from .isotropic import IsotropicTexture

#: kind name -> class; the store looks kinds up here.
KINDS = {cls.kind: cls for cls in (IsotropicTexture, BasicTexture, ImprovedTexture)}

__all__ = ["Texture", "BasicTexture", "ImprovedTexture", "IsotropicTexture", "KINDS"]
