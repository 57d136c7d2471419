"""Settings of the ROS 2 bridge (``MM_ROS2_*``)."""

from __future__ import annotations

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from shared import keys
from shared.settings import MMSettings


class Ros2Settings(MMSettings):
    """Environment variables ``MM_ROS2_<FIELD>``."""

    model_config = SettingsConfigDict(env_prefix="MM_ROS2_")

    hand: str = Field(
        default=keys.DEFAULT_HAND, pattern=keys.CHUNK_PATTERN, description="hand id in mm/ keys"
    )
    domain_id: int = Field(default=0, ge=0, le=232, description="ROS_DOMAIN_ID")
    node: str = Field(
        default="mm_bridge", pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", description="ROS 2 node name"
    )
    namespace: str = Field(default="/", description="the node's namespace")
    joint_states_topic: str | None = Field(
        default=None, description="JointState of the hand (default /<hand>/joint_states)"
    )
    cap_topic: str | None = Field(
        default=None, description="JointState of the cap (default /<hand>/cap/joint_states)"
    )
    command_topic: str | None = Field(
        default=None,
        description="Float64MultiArray of 24 targets (default /<hand>/joint_command)",
    )
    trajectory_topic: str | None = Field(
        default=None,
        description="JointTrajectory, one point (default /<hand>_trajectory_controller/command)",
    )
    clock: bool = Field(
        default=True, description="publish /clock (simulation time) for nodes with use_sim_time"
    )
    publish_every: int = Field(
        default=1, ge=1, le=1000, description="publish every n-th hand state (1: all, 250 Hz)"
    )
    depth: int = Field(default=10, ge=1, le=1000, description="QoS history depth (tokens)")

    @field_validator(
        "namespace", "joint_states_topic", "cap_topic", "command_topic", "trajectory_topic"
    )
    @classmethod
    def _ros_name(cls, v: str | None) -> str | None:
        if v is None or v == "/":
            return v
        return keys.ros2_name(v)

    def topics(self) -> dict[str, str]:
        h = self.hand
        return {
            "joint_states": self.joint_states_topic or f"/{h}/joint_states",
            "cap": self.cap_topic or f"/{h}/cap/joint_states",
            "command": self.command_topic or f"/{h}/joint_command",
            "trajectory": self.trajectory_topic or f"/{h}_trajectory_controller/command",
        }
