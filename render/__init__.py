"""Rendering of 3D Gaussian splats: cameras, Warp tile rasterizer, NumPy reference, SH colours, ground,
PLY-to-PNG, video and galleries.

Importing this package defines Warp kernels but compiles nothing and does not initialise CUDA;
kernels compile on the first ``rasterize`` call per device.
"""

from ._kernels import LOW_PASS, NEAR_PLANE
from .camera import Camera, frame_points
from .camera_paths import AUTO_DIRECTION, FollowCamera, OrbitPath, auto_camera, framing_distance, orbit_camera, with_intrinsics
from .ground import concatenate_gaussians, ground_checkerboard
from .image import gallery, tile_grid, video_frames, video_key_frames, write_png
from .ply_view import PlyRender, default_view, render_ply
from .rasterize import RenderOutput, rasterize, render_cloud
from .reference import rasterize_reference
from .sh import colors_from_sh, colors_from_sh_device, eval_sh
from .video import VideoReader, VideoWriter, concat_videos, read_video_frame_count, to_uint8, write_video

__all__ = [
    "NEAR_PLANE",
    "LOW_PASS",
    "Camera",
    "frame_points",
    "orbit_camera",
    "OrbitPath",
    "FollowCamera",
    "with_intrinsics",
    "framing_distance",
    "auto_camera",
    "AUTO_DIRECTION",
    "RenderOutput",
    "rasterize",
    "render_cloud",
    "rasterize_reference",
    "eval_sh",
    "colors_from_sh",
    "colors_from_sh_device",
    "ground_checkerboard",
    "concatenate_gaussians",
    "PlyRender",
    "default_view",
    "render_ply",
    "write_png",
    "gallery",
    "video_key_frames",
    "video_frames",
    "tile_grid",
    "VideoWriter",
    "VideoReader",
    "write_video",
    "concat_videos",
    "read_video_frame_count",
    "to_uint8",
]
