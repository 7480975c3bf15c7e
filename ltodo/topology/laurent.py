"""Laurent polynomials in one variable with integer coefficients, exact.

Knot invariants here are Laurent polynomials (the Jones polynomial has negative powers of ``t``, the
Kauffman bracket has negative powers of ``A``). Python ints keep every coefficient exact, which is the
point: two knots are told apart by comparing polynomials for equality, so floating point is no use.
The variable's name is not stored; each function that returns a :class:`Laurent` says which it is.

>>> p = Laurent.from_coeffs([1, -1, 1])       # 1 - t + t^2
>>> (p * p).coeffs
(1, -2, 3, -2, 1)
>>> str(Laurent(-2, (1, 0, 1)))
'1 + t^-2'
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class Laurent:
    """``sum(coeffs[i] * x**(low + i))``, normalised: no zero coefficient at either end.

    The zero polynomial is ``Laurent(0, ())``. Instances are hashable and compare by value.
    """

    low: int
    coeffs: tuple[int, ...]

    def __post_init__(self) -> None:
        coeffs = tuple(int(c) for c in self.coeffs)
        start = 0
        while start < len(coeffs) and coeffs[start] == 0:
            start += 1
        end = len(coeffs)
        while end > start and coeffs[end - 1] == 0:
            end -= 1
        low = self.low + start if end > start else 0
        object.__setattr__(self, "coeffs", coeffs[start:end])
        object.__setattr__(self, "low", int(low))

    # construction ---------------------------------------------------------------------------------

    @classmethod
    def from_coeffs(cls, coeffs: Iterable[int], low: int = 0) -> Laurent:
        """Coefficients from ``x**low`` upward."""
        return cls(low, tuple(coeffs))

    @classmethod
    def from_terms(cls, terms: Mapping[int, int]) -> Laurent:
        """From ``{exponent: coefficient}``."""
        terms = {e: c for e, c in terms.items() if c}
        if not terms:
            return cls(0, ())
        lo, hi = min(terms), max(terms)
        return cls(lo, tuple(terms.get(e, 0) for e in range(lo, hi + 1)))

    @classmethod
    def monomial(cls, exponent: int, coeff: int = 1) -> Laurent:
        return cls(exponent, (coeff,))

    @classmethod
    def one(cls) -> Laurent:
        return cls(0, (1,))

    # queries ---------------------------------------------------------------------------------------

    @property
    def high(self) -> int:
        """Highest exponent (equals ``low`` for a monomial; 0 for the zero polynomial)."""
        return self.low + len(self.coeffs) - 1 if self.coeffs else 0

    @property
    def span(self) -> int:
        """``high - low``: for an alternating knot's Jones polynomial this is its crossing number."""
        return self.high - self.low if self.coeffs else 0

    def is_zero(self) -> bool:
        return not self.coeffs

    def is_one(self) -> bool:
        return self.low == 0 and self.coeffs == (1,)

    def terms(self) -> dict[int, int]:
        return {self.low + i: c for i, c in enumerate(self.coeffs) if c}

    def __call__(self, x: int) -> int:
        """Exact value at a nonzero integer (at 0 only when there are no negative powers)."""
        if self.low < 0 and x == 0:
            raise ZeroDivisionError("negative powers at x = 0")
        from fractions import Fraction

        total = Fraction(0)
        for e, c in self.terms().items():
            total += c * Fraction(x) ** e
        if total.denominator != 1:
            raise ValueError(f"value at {x} is not an integer: {total}")
        return int(total)

    # arithmetic ------------------------------------------------------------------------------------

    def __add__(self, other: Laurent) -> Laurent:
        if not self.coeffs:
            return other
        if not other.coeffs:
            return self
        lo = min(self.low, other.low)
        hi = max(self.high, other.high)
        out = [0] * (hi - lo + 1)
        for i, c in enumerate(self.coeffs):
            out[self.low - lo + i] += c
        for i, c in enumerate(other.coeffs):
            out[other.low - lo + i] += c
        return Laurent(lo, tuple(out))

    def __neg__(self) -> Laurent:
        return Laurent(self.low, tuple(-c for c in self.coeffs))

    def __sub__(self, other: Laurent) -> Laurent:
        return self + (-other)

    def __mul__(self, other: Laurent | int) -> Laurent:
        if isinstance(other, int):
            return Laurent(self.low, tuple(c * other for c in self.coeffs))
        if not self.coeffs or not other.coeffs:
            return Laurent(0, ())
        out = [0] * (len(self.coeffs) + len(other.coeffs) - 1)
        for i, a in enumerate(self.coeffs):
            if a:
                for j, b in enumerate(other.coeffs):
                    out[i + j] += a * b
        return Laurent(self.low + other.low, tuple(out))

    __rmul__ = __mul__

    def __pow__(self, k: int) -> Laurent:
        if k < 0:
            raise ValueError("negative power of a polynomial")
        result = Laurent.one()
        base = self
        while k:
            if k & 1:
                result = result * base
            base = base * base
            k >>= 1
        return result

    def shift(self, k: int) -> Laurent:
        """Multiply by ``x**k``."""
        return Laurent(self.low + k, self.coeffs) if self.coeffs else self

    def inverse_variable(self) -> Laurent:
        """Substitute ``x -> 1/x`` (the mirror image, for the Jones polynomial in ``t``)."""
        return Laurent(-self.high, tuple(reversed(self.coeffs))) if self.coeffs else self

    def divide_exact(self, other: Laurent) -> Laurent | None:
        """``self / other`` when it is a Laurent polynomial with integer coefficients, else None."""
        if not other.coeffs:
            raise ZeroDivisionError("division by the zero polynomial")
        if not self.coeffs:
            return self
        num = list(self.coeffs)
        den = other.coeffs
        if len(num) < len(den):
            return None
        lead = den[-1]
        quot = [0] * (len(num) - len(den) + 1)
        for i in range(len(quot) - 1, -1, -1):
            c = num[i + len(den) - 1]
            if c % lead:
                return None
            q = c // lead
            quot[i] = q
            if q:
                for j, d in enumerate(den):
                    num[i + j] -= q * d
        if any(num):
            return None
        return Laurent(self.low - other.low, tuple(quot))

    # display ---------------------------------------------------------------------------------------

    def format(self, var: str = "t") -> str:
        if not self.coeffs:
            return "0"
        parts: list[str] = []
        for e in range(self.high, self.low - 1, -1):
            c = self.coeffs[e - self.low]
            if not c:
                continue
            mag = abs(c)
            if e == 0:
                body = str(mag)
            else:
                power = var if e == 1 else f"{var}^{e}"
                body = power if mag == 1 else f"{mag}*{power}"
            sign = "-" if c < 0 else "+"
            parts.append(f"{sign} {body}" if parts else ("-" + body if c < 0 else body))
        return " ".join(parts)

    def __str__(self) -> str:
        return self.format("t")
