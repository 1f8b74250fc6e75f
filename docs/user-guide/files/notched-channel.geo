// A channel 40 d x 20 d (d = 1 mm) with a rectangular notch in its bottom wall.
// Boundaries (physical curves): "bottom" (the notched wall), "top", "inlet", "outlet";
// the surface is "granular". Element size 0.5 d, 0.25 d at the notch corners.
L = 0.04;  H = 0.02;  a = 0.01;  b = 0.016;  depth = 0.004;
h = 0.0005;  hc = 0.00025;
Point(1) = {0, 0, 0, h};        Point(2) = {a, 0, 0, hc};
Point(3) = {a, depth, 0, hc};   Point(4) = {b, depth, 0, hc};
Point(5) = {b, 0, 0, hc};       Point(6) = {L, 0, 0, h};
Point(7) = {L, H, 0, h};        Point(8) = {0, H, 0, h};
Line(1) = {1, 2};  Line(2) = {2, 3};  Line(3) = {3, 4};  Line(4) = {4, 5};
Line(5) = {5, 6};  Line(6) = {6, 7};  Line(7) = {7, 8};  Line(8) = {8, 1};
Curve Loop(1) = {1, 2, 3, 4, 5, 6, 7, 8};
Plane Surface(1) = {1};
Physical Curve("bottom", 1) = {1, 2, 3, 4, 5};
Physical Curve("outlet", 2) = {6};
Physical Curve("top", 3) = {7};
Physical Curve("inlet", 4) = {8};
Physical Surface("granular", 1) = {1};
