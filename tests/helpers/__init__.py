"""Builders shared by more than one test module: synthetic avatars and scenes with known
answers, camera rigs, clips, glTF readers, job submission and test stacks. Test modules
import from here, never from one another."""
