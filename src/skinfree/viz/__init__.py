"""Pictures and exports: shaded mesh previews, videos, glTF / OBJ / PLY, the evaluation report, the 3D viewer."""
