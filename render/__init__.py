"""Rendering of 3D Gaussian splats: camera, Warp tile rasterizer, NumPy reference, SH colours, video.

Importing this package defines Warp kernels but compiles nothing and does not initialise CUDA;
kernels compile on the first ``rasterize`` call per device.
"""

from .camera import Camera, frame_points
from .rasterize import RenderOutput, rasterize, render_cloud
from .reference import rasterize_reference
from .sh import colors_from_sh, eval_sh
from .video import VideoWriter, read_video_frame_count, to_uint8, write_video

__all__ = [
    "Camera",
    "frame_points",
    "RenderOutput",
    "rasterize",
    "render_cloud",
    "rasterize_reference",
    "eval_sh",
    "colors_from_sh",
    "VideoWriter",
    "write_video",
    "read_video_frame_count",
    "to_uint8",
]
