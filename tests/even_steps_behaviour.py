"""An example attack behaviour in one module (docs/extending.md): a denied edge's message is
dropped at even steps only and forwarded at odd ones. Importing it registers
``[attack] behaviour = "even_steps"`` (a scenario may name it ``"even_steps_behaviour:even_steps"``,
so that the jammer process of ``nashnet run`` imports it too)."""
from nashnet.core.behaviour import DROP, FORWARD, Behaviour, register_behaviour


class EvenSteps(Behaviour):
    def decide(self, denied, edge, k):
        return DROP if edge in denied and k % 2 == 0 else FORWARD


register_behaviour("even_steps", EvenSteps())
