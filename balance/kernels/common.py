"""Small Warp functions shared by the kernels (angles, frames, shapes)."""

import warp as wp

PI = wp.constant(3.14159265358979)


@wp.func
def wrap_angle(a: float):
    """Wrap an angle to (-pi, pi] [rad]."""
    return a - 2.0 * PI * wp.ceil((a - PI) / (2.0 * PI))


@wp.func
def euler_xyz(q: wp.quat):
    """Roll, pitch, yaw of a unit quaternion (x, y, z, w) as Isaac Gym's get_euler_xyz defines them
    (R = Rz(yaw) Ry(pitch) Rx(roll)), each wrapped to (-pi, pi]."""
    x = q[0]
    y = q[1]
    z = q[2]
    w = q[3]
    roll = wp.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = wp.asin(wp.clamp(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = wp.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return wp.vec3(wrap_angle(roll), wrap_angle(pitch), wrap_angle(yaw))


@wp.func
def box_lowest_z(tf: wp.transform, center: wp.vec3, half: wp.vec3):
    """Lowest world z of a box with centre ``center`` and half extents ``half`` in the frame ``tf``."""
    c = wp.transform_point(tf, center)
    q = wp.transform_get_rotation(tf)
    ex = wp.quat_rotate(q, wp.vec3(half[0], 0.0, 0.0))
    ey = wp.quat_rotate(q, wp.vec3(0.0, half[1], 0.0))
    ez = wp.quat_rotate(q, wp.vec3(0.0, 0.0, half[2]))
    return c[2] - wp.abs(ex[2]) - wp.abs(ey[2]) - wp.abs(ez[2])


@wp.func
def capsule_lowest_z(tf: wp.transform, center: wp.vec3, radius: float, half_length: float, axis: int):
    """Lowest world z of a capsule (cylinder part of length 2 * half_length along local ``axis``)."""
    c = wp.transform_point(tf, center)
    a = wp.vec3(0.0)
    a[axis] = half_length
    d = wp.quat_rotate(wp.transform_get_rotation(tf), a)
    return c[2] - wp.abs(d[2]) - radius
