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
Node parameters without a running node.

One table per node (:data:`PARAMETERS` in :mod:`.driver`, :mod:`.attitude`, :mod:`.truth_sim`, the
shared cell model in :mod:`.cells`), the functions that validate values and build each node's
configuration, and :func:`.files.node_values` to read a params file. The nodes declare these
tables; the offline tools and benchmarks build the same configurations from a params file.
"""
