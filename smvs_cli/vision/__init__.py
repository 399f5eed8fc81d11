"""Vision: synthetic camera, dot tracking, pose estimation and camera sources (OpenCV).

OpenCV is imported lazily, inside the functions that need it.
"""
