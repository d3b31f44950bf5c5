from glob import glob

from setuptools import find_packages, setup

PACKAGE = "robot_phm"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/robots", glob("config/robots/*.urdf")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="robot_phm developers",
    maintainer_email="robot-phm@example.org",
    description="Quick positional health assessment of robot arms (NIST method), ROS 2 Jazzy",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "robot-phm = robot_phm.cli:main",
            "stereo_camera = robot_phm.nodes.stereo_camera:main",
            "sim_camera_driver = robot_phm.nodes.sim_camera_driver:main",
            "compensator = robot_phm.nodes.compensator:main",
            "joint_state_bridge = robot_phm.nodes.joint_state_bridge:main",
            "loop_executor = robot_phm.nodes.loop_executor:main",
            "health_estimator = robot_phm.nodes.health_estimator:main",
            "bag_recorder = robot_phm.nodes.recorder:main",
            "opcua_server = robot_phm.nodes.dashboards:opcua_main",
            "metrics_exporter = robot_phm.nodes.dashboards:metrics_main",
            "foxglove_bridge = robot_phm.nodes.dashboards:foxglove_main",
        ],
    },
)
