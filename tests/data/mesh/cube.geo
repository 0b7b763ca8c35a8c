// Unit cube meshed coarsely; the reference for the MSH 2.2/4.1 reader tests (see make_test_meshes.py).
SetFactory("OpenCASCADE");
Box(1) = {0, 0, 0, 1, 1, 1};
Mesh.MeshSizeMin = 0.6;
Mesh.MeshSizeMax = 0.6;
Physical Surface(3) = {1, 2, 3, 4, 5, 6};
Physical Volume(7) = {1};
Physical Point(9) = {1};
