# Copyright 2026 The ipss_ros Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Error hierarchy of the numpy core.

Core code never logs: it returns result objects or raises one of these, and the
ROS nodes decide what to log and count.
"""


class IpssError(Exception):
    """Base class of every error the ``ipss_ros`` core raises."""


class ConfigError(IpssError, ValueError):
    """A configuration value is wrong; the message names the key and why."""

    def __init__(self, key: str, why: str) -> None:
        super().__init__(f'{key}: {why}')
        self.key = key
        self.why = why


class InputError(IpssError, ValueError):
    """A measurement (one ADC frame, one bag record) cannot be used."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f'{reason}: {detail}')
        self.reason = reason
        self.detail = detail
