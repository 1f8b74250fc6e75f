// Half-pipe chute cross-section: a half disc of radius R [m] below a flat free surface
// at y = 0. Boundaries: "wall" (the rough pipe), "surface" (free, stress free).
R = 0.02;  h = 0.0012;
Point(1) = {0, 0, 0, h};
Point(2) = {R, 0, 0, h};
Point(3) = {0, -R, 0, h};
Point(4) = {-R, 0, 0, h};
Circle(1) = {2, 1, 3};
Circle(2) = {3, 1, 4};
Line(3) = {4, 2};
Curve Loop(1) = {1, 2, 3};
Plane Surface(1) = {1};
Physical Curve("wall", 1) = {1, 2};
Physical Curve("surface", 2) = {3};
Physical Surface("granular", 1) = {1};
