"""What a person looks at: the dream's figures and videos, the pygame window to play in the
dream, and the one-page viewer of trained runs."""
