"""Scene I/O: Gaussians and their PLY, cameras, label images, and the view helpers stages share.

Modules: gaussians (the Gaussians arrays), ply (INRIA PLY files), cameras (Camera and its
readers: COLMAP, 3DGS cameras.json, nerfstudio transforms.json), labels (label image folders),
files (atomic writes, PNG, safe .npz reading), views (which views and label images a stage uses);
formats (load_splat / save_splat: INRIA PLY, compressed PLY, SPZ, .splat; modules compressed_ply,
spz, splat, packed).

    from extrinsplat.io import load_ply, load_splat, load_cameras, load_label_folders
"""

from extrinsplat.io.cameras import Camera, CameraFormatError, load_cameras, scale_cameras
from extrinsplat.io.formats import load_splat, save_splat
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.io.labels import LabelFormatError, LabelSource, load_label_folders, read_label_image, save_label_images
from extrinsplat.io.packed import SplatFormatError
from extrinsplat.io.ply import PlyFileNotFoundError, PlyFormatError, load_ply, save_ply

__all__ = [
    "Camera",
    "CameraFormatError",
    "load_cameras",
    "scale_cameras",
    "Gaussians",
    "PlyFileNotFoundError",
    "PlyFormatError",
    "load_ply",
    "save_ply",
    "SplatFormatError",
    "load_splat",
    "save_splat",
    "LabelFormatError",
    "LabelSource",
    "load_label_folders",
    "read_label_image",
    "save_label_images",
]
