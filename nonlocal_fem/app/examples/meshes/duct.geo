// Rectangular duct cross-section, W x H [m], walls on all four sides.
// Boundaries: "bottom", "right", "top", "left"; surface "granular".
W = 0.02;  H = 0.02;  h = 0.001;   // 20 d x 20 d with d = 1 mm, element size 1 d
Point(1) = {0, 0, 0, h};  Point(2) = {W, 0, 0, h};
Point(3) = {W, H, 0, h};  Point(4) = {0, H, 0, h};
Line(1) = {1, 2};  Line(2) = {2, 3};  Line(3) = {3, 4};  Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};
Physical Curve("bottom", 1) = {1};
Physical Curve("right", 2) = {2};
Physical Curve("top", 3) = {3};
Physical Curve("left", 4) = {4};
Physical Surface("granular", 1) = {1};
