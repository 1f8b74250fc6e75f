// V-shaped chute (a user-style section): walls from the apex (0, 0) to the rims
// (+-20 mm, 15 mm), a flat free surface between the rims. Boundaries: "walls", "surface".
h = 1.2e-3;
Point(1) = {0, 0, 0, h}; Point(2) = {0.02, 0.015, 0, h}; Point(3) = {-0.02, 0.015, 0, h};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 1};
Curve Loop(1) = {1, 2, 3}; Plane Surface(1) = {1};
Physical Curve("walls", 1) = {1, 3}; Physical Curve("surface", 2) = {2};
Physical Surface("granular", 1) = {1};
