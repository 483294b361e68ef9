"""atp_client: the thin client for the atp planning service. Imports no torch.

    from atp_client import Client
    with Client() as client:
        plan = client.plan([0, -0.7, 0.2], c=1, z=[0, 1.2, 0, 0, 0])
"""

from atp_client.client import Client
from atp_client.errors import (AtpClientError, ConnectError, InfeasibleConstraints, InternalError, InvalidArgument, ProtocolError,
                               ServiceError, ServiceTimeout, ServiceUnavailable, UnknownModel, UnreachableGoal)
from atp_client.plan import Encoding, Plan
from atp_client.zconfig import ZenohSettings

__all__ = ["Client", "Plan", "Encoding", "ZenohSettings", "AtpClientError", "ServiceError", "InvalidArgument",
           "UnknownModel", "UnreachableGoal", "InfeasibleConstraints", "InternalError", "ServiceTimeout",
           "ServiceUnavailable", "ProtocolError", "ConnectError"]
