// Trapezoidal channel: bed of width B at y = 0, banks rising at 45 degrees to a flat
// free surface at y = D. Boundaries: "bed", "banks", "surface".
B = 0.02;  D = 0.012;  h = 0.001;
Point(1) = {0, 0, 0, h};  Point(2) = {B, 0, 0, h};
Point(3) = {B + D, D, 0, h};  Point(4) = {-D, D, 0, h};
Line(1) = {1, 2};  Line(2) = {2, 3};  Line(3) = {3, 4};  Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};
Physical Curve("bed", 1) = {1};
Physical Curve("banks", 2) = {2, 4};
Physical Curve("surface", 3) = {3};
Physical Surface("granular", 1) = {1};
