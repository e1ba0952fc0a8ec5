"""PyBullet backend: SceneSpec -> PyBullet bodies, joint servos, TinyRenderer cameras."""
