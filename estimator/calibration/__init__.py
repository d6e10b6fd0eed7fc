"""Camera calibration: boards (chessboard, ChArUco), intrinsics per camera, extrinsics of a
camera set with the world frame from a board on the floor (OpenCV underneath)."""
