#pragma once
// Degrees at every interface, radians inside the core (SPEC.md §1).

namespace photopose {

constexpr double kPi = 3.14159265358979323846;
constexpr double DegFromRad(double rad) { return rad * (180.0 / kPi); }
constexpr double RadFromDeg(double deg) { return deg * (kPi / 180.0); }

}  // namespace photopose
